"""The host loop: compile, equilibrate, measure in chunks, with progress and stop rules.

Contract
--------
* ``simulate(scene, replicas, collisions_per_particle, equilibrate, seed)``
  builds the initial ensemble (:mod:`jaxdem.ensemble`), compiles
  ``jit(vmap(run_chunk(scene)))`` ahead of time (:func:`compile_ensemble`,
  split over devices with :mod:`jaxdem.sharding` when asked) and runs it in
  chunks from the host: every replica does the same number of collisions per
  chunk (so no replica idles inside the batched ``while_loop`` for long),
  progress goes to stderr between chunks, the chunk tallies are summed on the
  host in float64, and :mod:`jaxdem.results` turns them into the result.
* Run length is counted as in Hunt (1997): collisions per particle
  = 2 x (collisions) / N; a replica performs
  ``round(collisions_per_particle * N / 2)`` collisions.  Diffusion scenes
  advance in sample intervals of simulated time instead.
* Replicas whose status is not OK are excluded from every mean and counted
  in ``status``; nothing they measured is averaged in.
* Nothing here holds physics: the engine and the observers do.
"""

from __future__ import annotations

import functools
import math
import time

import jax
import numpy as np

from . import diffusion as _diffusion
from .engine import EngineConfig, EngineState, Status, compiler_options, run_chunk, run_sampled
from .ensemble import collisions_per_replica, initial_ensemble
from .progress import Progress
from .results import EnsembleResult, RunData, measure
from .scene import Scene
from .stats import mean_sem
from .thermal import THERMAL_WARMUP

__all__ = ["simulate", "compile_ensemble", "batched", "resolve_devices", "event_budget",
           "kinetic_energy", "TARGETS"]


def _check_run_arguments(replicas, collisions_per_particle, equilibrate):
    if isinstance(replicas, bool) or int(replicas) != replicas or replicas < 1:
        raise ValueError(f"replicas must be an integer >= 1, got {replicas!r}")
    for name, value in (("collisions", collisions_per_particle), ("equilibrate", equilibrate)):
        if not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(value):
            raise ValueError(f"{name} (collisions per particle) must be a finite number, got {value!r}")
    if collisions_per_particle <= 0:
        raise ValueError(
            f"collisions (collisions per particle) must be > 0, got {collisions_per_particle}")
    if equilibrate < 0:
        raise ValueError(f"equilibrate (collisions per particle) must be >= 0, got {equilibrate}")


@functools.lru_cache(maxsize=None)
def batched(chunk_fn, devices=None):
    """``jit(vmap(chunk_fn))`` over the leading replica axis (the engine's batched
    loop), split over ``devices`` (a tuple of JAX devices) when more than one is
    given; cached per variant.  ``chunk_fn`` is ``run_chunk(scene)`` or
    ``run_sampled(scene)``."""
    if devices is not None and len(devices) > 1:
        from .sharding import replica_mesh, sharded

        return sharded(chunk_fn, replica_mesh(devices))
    return jax.jit(jax.vmap(chunk_fn, in_axes=(0, None, None)),
                   compiler_options=compiler_options())


def compile_ensemble(scene: Scene, state: EngineState, sampled: bool = False, devices=None):
    """Ahead-of-time compiled batched chunk (or sampled chunk) for ``state``'s shapes.

    Returns (fn, seconds).
    """
    t0 = time.perf_counter()
    fn = run_sampled(scene) if sampled else run_chunk(scene)
    fn = batched(fn, devices).lower(state, np.int32(1), np.int32(1)).compile()
    return fn, time.perf_counter() - t0


def resolve_devices(devices, replicas: int | None = None):
    """The devices to split ``replicas`` over: a tuple of two or more devices, or
    None for one device.

    ``devices``: None (default: every local device, at most one per replica --
    with :mod:`jaxdem.config` these are one host device per core on a CPU), an
    int (the first that many local devices; 0: all of them; 1: one device), or
    a sequence of JAX devices.
    """
    available = jax.local_devices()
    if devices is None:
        chosen = tuple(available[: max(1, min(len(available), replicas or len(available)))])
    elif isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        if devices < 0:
            raise ValueError(f"devices must be >= 0 (0: all local devices), got {devices}")
        if devices > len(available):
            raise ValueError(f"devices = {devices} but {len(available)} local device(s) exist")
        chosen = tuple(available[: devices or len(available)])
    elif isinstance(devices, (list, tuple)) and devices and all(
            isinstance(d, jax.Device) for d in devices):
        chosen = tuple(devices)
    else:
        raise ValueError(f"devices must be None, an integer >= 0 or a list of JAX devices, "
                         f"got {devices!r}")
    return chosen if len(chosen) > 1 else None


def event_budget(n_collisions: int, n_disks: int) -> int:
    """Events a replica may spend on ``n_collisions`` collisions before it is flagged
    EVENT_BUDGET.  Stale and horizon events are O(1) per collision (measured
    1.4-3.6 events per collision from nu = 0.68 to a 3-disk dilute box); 64x is a
    generous cap that still stops a replica stuck in zero-time events."""
    return int(min(64 * n_collisions + 16 * n_disks + 1024, 2**31 - 1))


def _run_phase(step, state, amount, progress, label, record, budget, first_chunk, stop=None,
               conserves_energy=True):
    """Advance all replicas by ``amount`` units each, in chunks of about a second.

    A unit is a collision for ``run_chunk`` and a sample interval for
    ``run_sampled``; ``budget(chunk)`` gives the event budget of a chunk.
    Returns the state and, if ``record``, the list of chunk tallies and the
    replicas' kinetic energies at the start of each chunk (the units of the
    chunk, :class:`~jaxdem.results.RunData`): measured from the state before
    every chunk, or once at the start when the collision law conserves energy
    (the same number to round-off, without a transfer per chunk).  ``stop``
    (optional) is called with the state, the tallies and the energies so far
    after each chunk and ends the phase early when it returns True.
    """
    done = 0
    chunk = max(1, min(amount, first_chunk))  # a short first chunk calibrates the rest
    tallies, energies = [], []
    energy = kinetic_energy(state) if record else None
    while done < amount:
        chunk = min(chunk, amount - done)
        if record:
            if not conserves_energy and tallies:
                energy = kinetic_energy(state)
            energies.append(energy)
        t0 = time.perf_counter()
        state, tally = step(state, np.int32(chunk), np.int32(budget(chunk)))
        tally = jax.tree_util.tree_map(np.asarray, tally)
        seconds = time.perf_counter() - t0
        if record:
            tallies.append(tally)
        done += chunk
        progress.update(label, done, amount)
        # Aim at ~1 s chunks (progress and status checks), at least 8 chunks for blocking.
        rate = chunk / max(seconds, 1e-6)
        chunk = int(max(1, min(rate * 1.0, max(amount // 8, 1), 2**24)))
        if not np.any(np.asarray(state.status) == Status.OK):
            break
        if stop is not None and stop(state, tallies, energies):
            break
    return state, tallies, energies


def kinetic_energy(state) -> np.ndarray:
    """Each replica's kinetic energy sum m |v|^2 / 2 (m = 1), host float64, (R,)."""
    return 0.5 * np.sum(np.asarray(state.velocity, np.float64) ** 2, axis=(-2, -1))


def _targets(scene: Scene) -> dict:
    """{quantity: observer} of what ``target_sem`` may watch in this scene."""
    return {q: o for o in EngineConfig.from_scene(scene).observers for q in o.targets}


#: Quantities ``simulate(target_sem=...)`` can watch (``k_flux``: first thermal channel).
TARGETS = ("mean_free_path", "collision_frequency", "pressure", "k_flux")


def _target_stop(scene, quantity, target, min_chunks=4):
    """A ``stop`` callback: True once the relative sem over healthy replicas of
    ``quantity`` is <= ``target``, measured from the tallies so far exactly as
    the final result will be."""
    if quantity not in TARGETS:
        raise ValueError(f"target_quantity must be one of {', '.join(TARGETS)}, got {quantity!r}")
    observer = _targets(scene).get(quantity)
    if observer is None:
        raise ValueError(f"target_quantity {quantity} needs thermal channels (bifo or sigma)")
    if not (isinstance(target, (int, float)) and math.isfinite(target) and target > 0):
        raise ValueError(f"target_sem must be a finite relative error > 0, got {target!r}")

    def stop(state, tallies, energies):
        if len(tallies) < min_chunks:
            return False
        per_replica = {}
        observer.measure(RunData(scene, tallies, energies, state), per_replica, {}, {})
        values = per_replica[quantity]
        values = values[:, 0] if values.ndim > 1 else values
        q = mean_sem(values, np.asarray(state.status) == Status.OK)
        return q["n"] >= 2 and abs(q["sem"]) <= target * abs(q["mean"])

    return stop


def simulate(scene: Scene, replicas: int = 1, collisions_per_particle: float = 100.0,
             equilibrate: float = 0.0, seed: int = 0, positions=None,
             progress: bool | None = None, target_sem: float | None = None,
             target_quantity: str = "mean_free_path", devices=None) -> EnsembleResult:
    """Run an ensemble of ``replicas`` independent replicas of ``scene``.

    ``collisions_per_particle`` are measured after ``equilibrate`` collisions
    per particle have been discarded.  ``progress``: draw a progress bar on
    stderr (default: only when stderr is a terminal and the run is long).
    ``target_sem``: stop measuring as soon as the relative standard error (over
    replicas, needs >= 2) of ``target_quantity`` is at or below it, checked
    after every chunk; ``collisions_per_particle`` is then the maximum.  Not
    available for diffusion scenes (their curves are analysed at the end).
    ``devices``: how to split the replica axis over devices (default: every
    local device -- one per core on a CPU, :mod:`jaxdem.config` -- at most one per
    replica; an int: that many local devices, 0 for all, 1 for one; or a list of
    devices); the replica count is padded to a multiple internally (see
    :mod:`jaxdem.sharding`), results are the same bit for bit.
    """
    _check_run_arguments(replicas, collisions_per_particle, equilibrate)
    stop = None
    if target_sem is not None:
        if scene.diffusion:
            raise ValueError("target_sem is not available for diffusion scenes; give a run length")
        if replicas < 2:
            raise ValueError("target_sem needs replicas >= 2 (its error is over replicas)")
        stop = _target_stop(scene, target_quantity, target_sem)
    devices = resolve_devices(devices, int(replicas))
    state, vel0 = initial_ensemble(scene, int(replicas), seed, positions)
    n = scene.n_disks
    bar = Progress(enabled=progress)
    # Compiled ahead of time so compile time is reported on its own.
    step, compile_seconds = compile_ensemble(scene, state, devices=devices)
    if scene.diffusion:
        sampled, seconds = compile_ensemble(scene, state, sampled=True, devices=devices)
        compile_seconds += seconds

    wall0 = time.perf_counter()
    if scene.thermal:
        # Warm-up of the heat flux (see jaxdem.thermal): at least THERMAL_WARMUP
        # collisions per particle, whatever sigma is.
        equilibrate = max(float(equilibrate), THERMAL_WARMUP)
    n_equil = collisions_per_replica(scene, equilibrate)
    conserves = EngineConfig.from_scene(scene).law.conserves_energy
    by_collisions = dict(budget=lambda chunk: event_budget(chunk, n), first_chunk=25 * n,
                         conserves_energy=conserves)
    if n_equil:
        state, _, _ = _run_phase(step, state, n_equil, bar, "equilibrate", False,
                                 **by_collisions)
    measure0 = time.perf_counter()
    if scene.diffusion:
        # Diffusion runs advance in sample intervals of simulated time; the run
        # length in collisions per particle is converted with the kinetic t_c.
        state = state._replace(diffusion=jax.vmap(_diffusion.reset)(state.diffusion))
        n_samples = max(2, int(math.ceil(
            collisions_per_particle * scene.collision_interval / scene.sample_time)))
        per_sample = int(math.ceil(n / 2.0 * scene.sample_time / scene.collision_interval))
        state, tallies, energies = _run_phase(sampled, state, n_samples, bar, "measure", True,
                                    budget=lambda chunk: event_budget(per_sample, n),
                                    first_chunk=16, conserves_energy=conserves)
    else:
        n_meas = max(1, collisions_per_replica(scene, collisions_per_particle))
        state, tallies, energies = _run_phase(step, state, n_meas, bar, "measure", True,
                                              stop=stop, **by_collisions)
    wall_seconds = time.perf_counter() - wall0
    measure_seconds = time.perf_counter() - measure0
    bar.close()

    per_replica, per_chunk, curves = measure(RunData(scene, tallies, energies, state), vel0,
                                             np.asarray(state.velocity, np.float64))
    return EnsembleResult(
        scene=scene, replicas=int(replicas), collisions_per_particle=float(collisions_per_particle),
        equilibrate=float(equilibrate), seed=int(seed), wall_seconds=wall_seconds,
        measure_seconds=measure_seconds, compile_seconds=compile_seconds,
        status=np.asarray(state.status), per_replica=per_replica, per_chunk=per_chunk,
        final_state=state, curves=curves)
