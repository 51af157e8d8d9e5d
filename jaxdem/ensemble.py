"""Replica ensembles: build, equilibrate, run in host-driven chunks, summarise.

Contract
--------
* ``initial_ensemble(scene, replicas, seed, positions=None)`` draws R
  independent initial states on the host (NumPy, float64; see
  :mod:`jaxdem.initial`) and stacks them into a batched
  :class:`~jaxdem.engine.EngineState` with a leading replica axis.
* ``simulate(scene, replicas, collisions_per_particle, equilibrate, seed)``
  runs ``jit(vmap(run_chunk(scene)))`` in chunks from the host: every replica
  does the same number of collisions per chunk (so no replica idles inside
  the vmapped ``while_loop`` for long), progress goes to stderr between
  chunks, and the chunk tallies are summed on the host in float64.
* Run length is counted as in Hunt (1997): collisions per particle
  = 2 x (collisions) / N, so a replica performs
  ``round(collisions_per_particle * N / 2)`` collisions.
* Replicas whose status is not OK are excluded from every mean and counted
  in ``status``; nothing they measured is averaged in.

Units of the summary (see README): lengths in d, velocities in sqrt(psi),
times in d / sqrt(psi).  ``granular_temperature`` itself is in the
simulation's velocity unit, the initial mean speed u_m (Hunt's scaling).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import theory
from . import diffusion as _diffusion
from .engine import (EngineState, Status, _predict_all, compiler_options, overlap_tol_sq,
                     run_chunk, run_sampled)
from .initial import hunt_velocities, initial_positions, validate_positions
from .progress import Progress
from .scene import Scene
from .stats import mean_sem
from .thermal import THERMAL_WARMUP, ThermalState

__all__ = ["initial_ensemble", "simulate", "EnsembleResult", "collisions_per_replica",
           "compile_ensemble", "kinetic_theory"]

#: Per-replica quantities summarised with mean +- sem (name -> unit in README).
OBSERVABLES = (
    "granular_temperature",
    "mean_free_path",
    "collision_frequency",
    "pressure",
    "energy_drift",
    "momentum",
    "min_separation",
    "collisions",
)


def collisions_per_replica(scene: Scene, collisions_per_particle: float) -> int:
    """Collisions one replica performs for ``collisions_per_particle`` (= 2 C / N)."""
    return int(round(collisions_per_particle * scene.n_disks / 2.0))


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


def initial_ensemble(scene: Scene, replicas: int, seed: int = 0, positions=None):
    """Batched initial state of ``replicas`` independent replicas.

    ``positions``: optional user positions, shape (N, 2) shared by all replicas
    or (R, N, 2); validated (inside [0, L), no overlap) before anything runs.
    Velocities are always Hunt's (see :func:`jaxdem.initial.hunt_velocities`).
    Returns ``(state, velocities0)`` with NumPy float64 initial velocities.
    """
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    n, L = scene.n_disks, scene.box_length
    if positions is not None:
        positions = np.asarray(positions, dtype=np.float64)
        if positions.ndim == 2:
            positions = np.broadcast_to(positions, (replicas,) + positions.shape)
        if positions.shape != (replicas, n, 2):
            raise ValueError(
                f"positions must have shape ({n}, 2) or ({replicas}, {n}, 2), got {positions.shape}")
        positions = np.stack([validate_positions(p, L) for p in positions])
    streams = np.random.SeedSequence(int(seed)).spawn(replicas)
    pos_all = np.empty((replicas, n, 2))
    vel_all = np.empty((replicas, n, 2))
    for r, stream in enumerate(streams):
        rng = np.random.default_rng(stream)
        vel_all[r] = hunt_velocities(n, rng)
        pos_all[r] = positions[r] if positions is not None else initial_positions(n, L, rng)
    dtype = jnp.dtype(scene.dtype)
    box = jnp.full((replicas,), L, dtype)
    # The first prediction is O(N^2) per replica: map over replicas in batches so
    # the temporaries stay ~2^22 pairs whatever R is.
    batch = max(1, min(replicas, 2**22 // (n * n)))
    tol_sq = jnp.full((replicas,), overlap_tol_sq(scene), dtype)
    state = _predict_ensemble(jnp.asarray(pos_all, dtype), jnp.asarray(vel_all, dtype), box,
                              tol_sq, batch_size=batch)
    if scene.thermal:
        state = state._replace(thermal=_initial_thermal(scene, pos_all, vel_all, seed, dtype))
    sqrt_psi = np.sqrt(np.sum(vel_all**2, axis=(1, 2)) / (2.0 * n))
    if scene.diffusion:
        # sample interval in each replica's own time unit: t_sim = t / psi_sim^(1/2)
        interval = jnp.asarray(scene.sample_time / sqrt_psi, dtype)
        origins = min(scene.diffusion_origins, scene.diffusion_lags)
        state = state._replace(diffusion=jax.vmap(
            lambda dt: _diffusion.initial_state(n, scene.diffusion_lags, origins, dt, dtype))(
                interval))
    if scene.speed_bins:
        # bins of C / C_bar over [0, 3), C_bar = (pi psi / 2)^(1/2) (eq. 8)
        width = 3.0 * np.sqrt(np.pi / 2.0) * sqrt_psi / scene.speed_bins
        state = state._replace(speed_bin_width=jnp.asarray(width, dtype))
    return state, vel_all


def _predict_one(args):
    return _predict_all(*args)


@functools.partial(jax.jit, static_argnames="batch_size")
def _predict_ensemble(positions, velocities, box, tol_sq, batch_size):
    """First predictions of every replica; jitted at module level so repeated
    ``simulate`` calls with the same shapes reuse one compilation."""
    return jax.lax.map(_predict_one, (positions, velocities, box, tol_sq),
                       batch_size=batch_size)


def _initial_thermal(scene, positions, velocities, seed, dtype):
    """theta uniform in [0, 1] per disk (Hunt), shared by all channels; phi = theta - y/L.

    sigma is given in d/psi^(1/2); each replica's clock runs in its own u_m units,
    so its rate is 1/sigma_sim = psi_sim^(1/2)/sigma.
    """
    replicas, n = positions.shape[:2]
    L = scene.box_length
    # A separate stream, so adding channels never changes the dynamics' initial state.
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E4]))
    theta = rng.uniform(0.0, 1.0, size=(replicas, n))
    deviation = theta - positions[:, :, 1] / L
    channels = len(scene.channel_sigma)
    sqrt_psi = np.sqrt(np.sum(velocities**2, axis=(1, 2)) / (2.0 * n))
    with np.errstate(divide="ignore"):
        inv_sigma = 1.0 / np.asarray(scene.channel_sigma)
    rate = sqrt_psi[:, None] * inv_sigma[None, :]
    return ThermalState(
        deviation=jnp.asarray(np.repeat(deviation[:, :, None], channels, axis=2), dtype),
        age=jnp.zeros((replicas, n), dtype),
        rate=jnp.asarray(rate, dtype),
        # only scenes with slices carry the slice spacing
        slice_spacing=jnp.full((replicas,), L / scene.slices, dtype) if scene.slices else None,
    )


@functools.lru_cache(maxsize=None)
def _batched(chunk_fn, devices=None):
    """``jit(vmap(chunk))`` over the leading replica axis, split over ``devices``
    (a tuple of JAX devices) when more than one is given; cached per variant."""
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
    fn = _batched(fn, devices).lower(state, np.int32(1), np.int32(1)).compile()
    return fn, time.perf_counter() - t0


def _resolve_devices(devices):
    """``devices``: None (one device), an int (the first that many local devices,
    or all of them with 0) or a sequence of devices.  Returns a tuple or None."""
    if devices is None:
        return None
    if isinstance(devices, (int, np.integer)) and not isinstance(devices, bool):
        available = jax.local_devices()
        if devices < 0:
            raise ValueError(f"devices must be >= 0 (0: all), got {devices}")
        if devices > len(available):
            raise ValueError(f"devices = {devices} but {len(available)} local device(s) exist")
        chosen = tuple(available[: devices or len(available)])
    else:
        chosen = tuple(devices)
    return chosen if len(chosen) > 1 else None


def _max_events(n_collisions: int, n_disks: int) -> int:
    # Stale and horizon events are O(1) per collision (measured 1.4-3.6 events per
    # collision from nu = 0.68 to a 3-disk dilute box); 64x is a generous cap that
    # still stops a replica stuck in zero-time events.
    return int(min(64 * n_collisions + 16 * n_disks + 1024, 2**31 - 1))


@dataclasses.dataclass
class EnsembleResult:
    """Outcome of :func:`simulate`: per-replica values and the ensemble summary."""

    scene: Scene
    replicas: int
    collisions_per_particle: float
    equilibrate: float
    seed: int
    wall_seconds: float                # equilibration + measurement, after compilation
    compile_seconds: float
    status: np.ndarray                 # (R,) int status codes
    per_replica: dict                  # name -> (R,) float64
    per_chunk: dict                    # name -> (chunks, R) float64, for blocking
    final_state: EngineState
    curves: dict = dataclasses.field(default_factory=dict)  # diffusion: lag_time, msd, vacf
    measure_seconds: float = math.nan  # the measurement phase alone

    @property
    def healthy(self) -> np.ndarray:
        return self.status == Status.OK

    @property
    def collisions_total(self) -> int:
        return int(np.sum(self.per_replica["collisions"]))

    def status_counts(self) -> dict:
        counts = {name: 0 for name in Status.NAMES.values()}
        for code in self.status:
            counts[Status.NAMES.get(int(code), f"code_{int(code)}")] += 1
        return {k: v for k, v in counts.items() if v or k == "ok"}

    def summary(self) -> dict:
        """The JSON object of ``jaxdem simulate --json`` (keys are a contract)."""
        healthy = self.healthy
        out = {
            "n": self.scene.n_disks,
            "nu": self.scene.solid_fraction,
            "replicas": self.replicas,
            "box_length": self.scene.box_length,
            "collisions_per_particle": self.collisions_per_particle,
            "equilibrate": self.equilibrate,
            "dtype": self.scene.dtype,
            "seed": self.seed,
            "wall_seconds": self.wall_seconds,
            "compile_seconds": self.compile_seconds,
            "collisions_total": self.collisions_total,
            # realised run length (differs from the request for diffusion scenes,
            # whose length is in time, and for runs stopped by target_sem)
            "collisions_per_particle_measured": 2.0 * self.collisions_total
            / (self.replicas * self.scene.n_disks),
            # measured collisions over the measurement phase's wall time
            "collisions_per_second": (self.collisions_total / self.measure_seconds
                                      if self.measure_seconds > 0 else math.nan),
            "measure_seconds": self.measure_seconds,
        }
        for name in OBSERVABLES:
            if name == "collisions":
                continue
            out[name] = mean_sem(self.per_replica[name], healthy, self.per_chunk.get(name))
        out["min_separation"]["min"] = float(np.min(
            np.where(healthy, self.per_replica["min_separation"], np.inf), initial=np.inf))
        out["status"] = self.status_counts()
        out["theory"] = kinetic_theory(self.scene.solid_fraction)
        if self.scene.thermal:
            out["conductivity"] = self._conductivity_summary()
        if self.scene.diffusion:
            out["diffusion"] = self._diffusion_summary()
        if self.scene.speed_bins:
            out["flight_time_by_speed"] = self._speed_bin_summary()
        return out

    def _diffusion_summary(self) -> dict:
        scene, healthy = self.scene, self.healthy
        q = {name: mean_sem(self.per_replica[f"D_{name}"], healthy) for name in ("xx", "yy", "xy")}
        q["green_kubo"] = mean_sem(self.per_replica["D_green_kubo"], healthy)
        q["theory"] = float(theory.self_diffusion(scene.solid_fraction))
        q["fit_window"] = list(scene.fit_window_time)
        q["sample_interval"] = scene.sample_time
        q["max_lag"] = float(self.curves["lag_time"][-1])
        return q

    def _speed_bin_summary(self) -> list:
        bins = self.scene.speed_bins
        ratio = self.per_replica["flight_time_ratio"]
        counts = self.per_replica["speed_bin_flights"]
        width = 3.0 / bins
        entries = []
        for b in range(bins):
            entry = {"speed": (b + 0.5) * width if b < bins - 1 else None,
                     "speed_range": [b * width, (b + 1) * width if b < bins - 1 else None],
                     "time_ratio": mean_sem(ratio[:, b], self.healthy),
                     "flights": int(counts[self.healthy, b].sum())}
            entries.append(entry)
        return entries

    def _conductivity_summary(self) -> list:
        scene, healthy = self.scene, self.healthy
        nu = scene.solid_fraction
        k_small = float(theory.conductivity_small_bifo(nu))
        sqrt_psi = np.sqrt(self.per_replica["granular_temperature"])
        entries = []
        for c, (bifo, sigma) in enumerate(zip(scene.channel_bifo, scene.channel_sigma)):
            def channel(name):
                series = self.per_chunk.get(name)
                return mean_sem(self.per_replica[name][:, c], healthy,
                                None if series is None else series[:, :, c])
            k_flux = channel("k_flux")
            ratio = mean_sem(self.per_replica["k_flux"][:, c] / k_small, healthy,
                             self.per_chunk["k_flux"][:, :, c] / k_small)
            entry = {
                "bifo": bifo,
                "sigma": sigma,
                # beta = u_m sigma / L with u_m = 1 and sigma in the simulation's time unit
                "beta": mean_sem(sigma / sqrt_psi / scene.box_length, healthy),
                "k_flux": k_flux,
                "k_slices": channel("k_slices") if scene.slices else None,
                "k_ratio": ratio,
                "theory": {
                    "k_eq15": float(theory.conductivity(nu, bifo)),
                    "k_ratio_eq22": float(theory.conductivity_ratio(bifo)),
                    "k_small_bifo_eq16": k_small,
                    "k_eq12": float(theory.conductivity_kt(nu)),
                },
            }
            entries.append(entry)
        return entries


def kinetic_theory(nu: float, g0_model: str = "henderson", alternative: bool = True) -> dict:
    """Kinetic-theory values under the summary's key names and units (eqs. 8-11, 13).

    With the paper's g0 (eq. 11); ``g0_virial`` repeats the g0-dependent values
    with the virial contact value, to show how much of a deviation is g0.
    """
    g0 = theory.contact_value(nu, g0_model)
    out = {
        "mean_free_path": float(theory.mean_free_path(nu, g0)),
        "collision_frequency": float(theory.collision_frequency(nu, 1.0, g0)),
        "collision_interval": float(theory.collision_interval(nu, 1.0, g0)),
        "mean_speed": float(theory.mean_speed()),
        "pressure": float(theory.compressibility_factor(nu, g0)),
        "contact_value": float(g0),
    }
    if alternative:
        alt = kinetic_theory(nu, "virial", alternative=False)
        out["g0_virial"] = {k: alt[k] for k in ("mean_free_path", "collision_frequency",
                                                 "pressure", "contact_value")}
    return out


def _observables(n_disks, psi, elapsed, collisions, flight_length, flights, virial):
    """Per-replica observables from summed tallies (NumPy, broadcasts over chunks)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        mean_free_path = flight_length / flights
        frequency = 2.0 * collisions / (n_disks * elapsed)          # per disk per time
        pressure = 1.0 + virial / (2.0 * elapsed * n_disks * psi)  # Z = PA/(N m psi)
    return {
        "mean_free_path": mean_free_path,
        "collision_frequency": frequency / np.sqrt(psi),          # in sqrt(psi)/d
        "pressure": pressure,
    }


def _conductivity(energy, elapsed, psi, norm):
    """k / (rho c d psi^(1/2)) = -(pi/4) Q / (norm T psi^(1/2))  (eq. 20, see jaxdem.thermal).

    ``energy`` is the summed slice crossings (norm = K slices) or the summed
    u_y phi integral (norm = L, the slice average); T is in the simulation's
    time unit and psi in its velocity unit, so T psi^(1/2) is nondimensional.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        return -(math.pi / 4.0) * energy / (norm * elapsed * np.sqrt(psi))


def _run_phase(batched, state, scene, amount, progress, label, record, budget, first_chunk,
               stop=None):
    """Advance all replicas by ``amount`` units each, in chunks of about a second.

    A unit is a collision for ``run_chunk`` and a sample interval for
    ``run_sampled``; ``budget(chunk)`` gives the event budget of a chunk.
    Returns the state and the list of chunk tallies (if ``record``).  ``stop``
    (optional) is called with the state and the tallies so far after each chunk
    and ends the phase early when it returns True.
    """
    collisions = amount
    done = 0
    chunk = max(1, min(collisions, first_chunk))  # a short first chunk calibrates the rest
    tallies = []
    while done < collisions:
        chunk = min(chunk, collisions - done)
        t0 = time.perf_counter()
        state, tally = batched(state, np.int32(chunk), np.int32(budget(chunk)))
        tally = jax.tree_util.tree_map(np.asarray, tally)
        seconds = time.perf_counter() - t0
        if record:
            tallies.append(tally)
        done += chunk
        progress.update(label, done, collisions)
        # Aim at ~1 s chunks (progress and status checks), at least 8 chunks for blocking.
        rate = chunk / max(seconds, 1e-6)
        chunk = int(max(1, min(rate * 1.0, max(collisions // 8, 1), 2**24)))
        if not np.any(np.asarray(state.status) == Status.OK):
            break
        if stop is not None and stop(state, tallies):
            break
    return state, tallies


#: Quantities ``simulate(target_sem=...)`` can watch (per-replica values from summed tallies).
TARGETS = ("mean_free_path", "collision_frequency", "pressure", "k_flux")


def _target_stop(scene, quantity, target, min_chunks=4):
    """A ``stop`` callback: True once the relative sem over healthy replicas of
    ``quantity`` (first thermal channel for k_flux) is <= ``target``."""
    if quantity not in TARGETS:
        raise ValueError(f"target_quantity must be one of {', '.join(TARGETS)}, got {quantity!r}")
    if quantity == "k_flux" and not scene.thermal:
        raise ValueError("target_quantity k_flux needs thermal channels (bifo or sigma)")
    if not (isinstance(target, (int, float)) and math.isfinite(target) and target > 0):
        raise ValueError(f"target_sem must be a finite relative error > 0, got {target!r}")

    def stop(state, tallies):
        if len(tallies) < min_chunks:
            return False
        psi = np.sum(np.asarray(state.velocity, np.float64) ** 2, axis=(1, 2)) / (2 * scene.n_disks)
        total = lambda f: np.sum([np.asarray(getattr(t, f), np.float64) for t in tallies], axis=0)
        if quantity == "k_flux":
            flux = np.sum([np.asarray(t.thermal.flux, np.float64)[:, 0] for t in tallies], axis=0)
            values = _conductivity(flux, total("elapsed"), psi, scene.box_length)
        else:
            values = _observables(scene.n_disks, psi, *(total(f) for f in (
                "elapsed", "collisions", "flight_length", "flights", "virial")))[quantity]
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
    ``devices``: split the replica axis over several devices (an int: that many
    local devices, 0 for all; or a list of devices); the replica count is padded
    to a multiple internally (see :mod:`jaxdem.sharding`), results are the same.
    """
    _check_run_arguments(replicas, collisions_per_particle, equilibrate)
    stop = None
    if target_sem is not None:
        if scene.diffusion:
            raise ValueError("target_sem is not available for diffusion scenes; give a run length")
        if replicas < 2:
            raise ValueError("target_sem needs replicas >= 2 (its error is over replicas)")
        stop = _target_stop(scene, target_quantity, target_sem)
    state, vel0 = initial_ensemble(scene, int(replicas), seed, positions)
    n = scene.n_disks
    bar = Progress(enabled=progress)
    devices = _resolve_devices(devices)
    # Compiled ahead of time so compile time is reported on its own.
    batched, compile_seconds = compile_ensemble(scene, state, devices=devices)
    if scene.diffusion:
        sampled, seconds = compile_ensemble(scene, state, sampled=True, devices=devices)
        compile_seconds += seconds

    wall0 = time.perf_counter()
    if scene.thermal:
        # Warm-up of the heat flux (see jaxdem.thermal): at least THERMAL_WARMUP
        # collisions per particle, whatever sigma is.
        equilibrate = max(float(equilibrate), THERMAL_WARMUP)
    n_equil = collisions_per_replica(scene, equilibrate)
    by_collisions = dict(budget=lambda chunk: _max_events(chunk, n), first_chunk=25 * n)
    if n_equil:
        state, _ = _run_phase(batched, state, scene, n_equil, bar, "equilibrate", False,
                              **by_collisions)
    vel_start = np.asarray(state.velocity, dtype=np.float64)
    measure0 = time.perf_counter()
    if scene.diffusion:
        # Diffusion runs advance in sample intervals of simulated time; the run
        # length in collisions per particle is converted with the kinetic t_c.
        state = state._replace(diffusion=jax.vmap(_diffusion.reset)(state.diffusion))
        n_samples = max(2, int(math.ceil(
            collisions_per_particle * scene.collision_interval / scene.sample_time)))
        per_sample = int(math.ceil(n / 2.0 * scene.sample_time / scene.collision_interval))
        state, tallies = _run_phase(sampled, state, scene, n_samples, bar, "measure", True,
                                    budget=lambda chunk: _max_events(per_sample, n),
                                    first_chunk=16)
    else:
        n_meas = max(1, collisions_per_replica(scene, collisions_per_particle))
        state, tallies = _run_phase(batched, state, scene, n_meas, bar, "measure", True,
                                    stop=stop, **by_collisions)
    wall_seconds = time.perf_counter() - wall0
    measure_seconds = time.perf_counter() - measure0
    bar.close()

    vel_end = np.asarray(state.velocity, dtype=np.float64)
    stack = {f: np.stack([np.asarray(getattr(t, f), np.float64) for t in tallies])
             for f in ("elapsed", "collisions", "flight_length", "flights", "virial",
                       "min_separation_sq")}
    totals = {f: v.sum(axis=0) for f, v in stack.items() if f != "min_separation_sq"}
    energy0 = 0.5 * np.sum(vel0**2, axis=(1, 2))
    energy_start = 0.5 * np.sum(vel_start**2, axis=(1, 2))
    energy_end = 0.5 * np.sum(vel_end**2, axis=(1, 2))
    psi = energy_start / n  # psi = <C^2>/2 = E/N for unit mass in 2D
    per_replica = _observables(n, psi, **totals)
    per_replica.update(
        granular_temperature=psi,
        energy_drift=(energy_end - energy0) / energy0,
        momentum=np.linalg.norm(vel_end.sum(axis=1), axis=-1) / np.sqrt(psi),
        min_separation=np.sqrt(stack["min_separation_sq"].min(axis=0)),
        collisions=totals["collisions"],
    )
    per_chunk = _observables(n, psi[None, :], **{f: stack[f] for f in totals})
    if scene.thermal:
        for name, field in (("k_flux", "flux"), ("k_slices", "slices")):
            if field == "slices" and not scene.slices:
                continue
            series = np.stack([np.asarray(getattr(t.thermal, field), np.float64) for t in tallies])
            # (chunks, R, C) -> per chunk and whole-run conductivities
            norm = scene.box_length if field == "flux" else scene.slices
            per_chunk[name] = _conductivity(series, stack["elapsed"][..., None], psi[None, :, None], norm)
            per_replica[name] = _conductivity(series.sum(axis=0), totals["elapsed"][:, None],
                                              psi[:, None], norm)
    curves = {}
    if scene.diffusion:
        curves = _diffusion_results(scene, tallies, psi, per_replica)
    if scene.speed_bins:
        _speed_bin_results(tallies, per_replica)
    return EnsembleResult(
        scene=scene, replicas=int(replicas), collisions_per_particle=float(collisions_per_particle),
        equilibrate=float(equilibrate), seed=int(seed), wall_seconds=wall_seconds,
        measure_seconds=measure_seconds,
        compile_seconds=compile_seconds, status=np.asarray(state.status), per_replica=per_replica,
        per_chunk=per_chunk, final_state=state, curves=curves)


def _diffusion_results(scene, tallies, psi, per_replica):
    """Per-replica D (MSD slopes, Green-Kubo) and per-replica curves, in d, psi^(1/2) units."""
    msd = sum(np.asarray(t.diffusion.msd, np.float64) for t in tallies)    # (R, G, 3)
    vacf = sum(np.asarray(t.diffusion.vacf, np.float64) for t in tallies)  # (R, G, 2)
    pairs = sum(np.asarray(t.diffusion.pairs, np.float64) for t in tallies)  # (R, G)
    replicas = msd.shape[0]
    out = {name: np.empty(replicas) for name in ("D_xx", "D_yy", "D_xy", "D_green_kubo")}
    msd_curves = np.empty_like(msd)
    vacf_curves = np.empty_like(vacf)
    window = scene.fit_window_time
    for r in range(replicas):
        sqrt_psi = math.sqrt(psi[r])
        # In each replica's units: t_sim = t / psi^(1/2); convert back after the fit.
        res = _diffusion.analyse(msd[r], vacf[r], pairs[r], scene.n_disks,
                                 scene.sample_time / sqrt_psi,
                                 (window[0] / sqrt_psi, window[1] / sqrt_psi))
        for name in out:
            out[name][r] = res[name] / sqrt_psi
        msd_curves[r] = res["msd"]
        vacf_curves[r] = res["vacf"] / psi[r]
    per_replica.update(out)
    lag_time = np.arange(scene.diffusion_lags) * scene.sample_time
    return {"lag_time": lag_time, "msd": msd_curves, "vacf": vacf_curves}


def _speed_bin_results(tallies, per_replica):
    """(l/C)/(lambda/C_bar) per speed bin and replica: mean flight time in the bin over the
    mean flight time of all flights (Fig. 6)."""
    flights = sum(np.asarray(t.speed_bins.flights, np.float64) for t in tallies)  # (R, B)
    times = sum(np.asarray(t.speed_bins.time, np.float64) for t in tallies)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_time = times.sum(axis=1) / flights.sum(axis=1)
        per_replica["flight_time_ratio"] = times / flights / mean_time[:, None]
    per_replica["speed_bin_flights"] = flights
