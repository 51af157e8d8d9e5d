"""Replica ensembles: R independent initial states stacked into one batched state.

Contract
--------
* ``initial_ensemble(scene, replicas, seed, positions=None)`` draws R
  independent initial states on the host (NumPy, float64; see
  :mod:`jaxdem.initial`) and stacks them into a batched
  :class:`~jaxdem.engine.EngineState` with a leading replica axis, with the
  optional parts the scene switches on (thermal channels, diffusion
  correlator, speed-bin width) and nothing else.
* Each replica runs in its own velocity unit, Hunt's initial mean speed u_m
  (velocities scaled to unit mean speed); per-replica numbers given in the
  scene's units (sigma in d/psi^(1/2), the sample interval, bin widths) are
  converted with that replica's initial psi here, once.  Everything reported
  later is converted back with the psi *measured* over the run
  (:mod:`jaxdem.results`).
* Run length is counted as in Hunt (1997): collisions per particle
  = 2 x (collisions) / N (:func:`collisions_per_replica`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import diffusion as _diffusion
from .engine import overlap_tol_sq, predict_all
from .law import LawParams
from .initial import hunt_velocities, initial_positions, validate_positions
from .observers.speed_bins import bin_width
from .scene import Scene
from .thermal import ThermalState

__all__ = ["initial_ensemble", "collisions_per_replica"]


def collisions_per_replica(scene: Scene, collisions_per_particle: float) -> int:
    """Collisions one replica performs for ``collisions_per_particle`` (= 2 C / N)."""
    return int(round(collisions_per_particle * scene.n_disks / 2.0))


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
        positions = np.stack([validate_positions(p, L, scene.tolerance) for p in positions])
    streams = np.random.SeedSequence(int(seed)).spawn(replicas)
    pos_all = np.empty((replicas, n, 2))
    vel_all = np.empty((replicas, n, 2))
    for r, stream in enumerate(streams):
        rng = np.random.default_rng(stream)
        vel_all[r] = hunt_velocities(n, rng)
        pos_all[r] = positions[r] if positions is not None else initial_positions(n, L, rng)
    dtype = jnp.dtype(scene.dtype)
    box = jnp.full((replicas,), L, dtype)
    tol_sq = jnp.full((replicas,), overlap_tol_sq(scene), dtype)
    # replicas in batches of ~2^20 / N^2 (each replica's rows are themselves
    # computed in batches of ~2^20 pair slots: memory stays O(N) per replica)
    state = _predict_ensemble(jnp.asarray(pos_all, dtype), jnp.asarray(vel_all, dtype), box,
                              tol_sq, batch_size=max(1, min(replicas, 2**20 // (n * n))))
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
        state = state._replace(speed_bin_width=jnp.asarray(bin_width(scene.speed_bins, sqrt_psi),
                                                           dtype))
    if scene.dissipative:
        # a threshold speed and a contact time given in the initial state's
        # sqrt(psi_0), d/sqrt(psi_0) units, in each replica's own units
        full = lambda v: jnp.asarray(np.broadcast_to(v, (replicas,)), dtype)
        state = state._replace(
            law=LawParams(restitution=full(scene.restitution),
                          threshold=full((scene.restitution_threshold or 0.0) * sqrt_psi),
                          contact_time=full((scene.tc or 0.0) / sqrt_psi)),
            kinetic_energy=jnp.asarray(0.5 * np.sum(vel_all**2, axis=(1, 2)), jnp.float64))
    return state, vel_all


@functools.partial(jax.jit, static_argnames="batch_size")
def _predict_ensemble(positions, velocities, box, tol_sq, batch_size):
    """First predictions of every replica; jitted at module level so repeated
    ``simulate`` calls with the same shapes reuse one compilation."""
    return jax.lax.map(lambda a: predict_all(*a), (positions, velocities, box, tol_sq),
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
