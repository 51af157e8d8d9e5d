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
* Disks of their own sizes (``Scene.diameters``) carry radius and inverse
  mass per disk; their velocities are Hunt's divided by sqrt(m) (every
  species at one temperature), the centre-of-mass velocity removed and the
  whole rescaled to Hunt's psi.  Rough disks carry angular velocities,
  Maxwellian with psi_rot = ``Scene.spin_ratio`` x psi exactly (a separate
  random stream, so the translational start is the same as a smooth scene's).
* :func:`energies` is the one place the kinetic energies of a state are
  computed (translational sum m |v|^2/2 and rotational sum I omega^2/2).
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
from .observers import profiles as _profiles
from .observers import transport as _transport
from .observers.tracer import start_tracer
from .scene import Scene
from .status import Status
from .space import LEES_EDWARDS, boundary_for, streaming_velocity
from . import thermal as _thermal_modes
from .thermal import ThermalState

__all__ = ["initial_ensemble", "collisions_per_replica", "energies", "law_params",
           "moments_of_inertia", "disk_velocities", "isokinetic",
           "peculiar_velocities", "rebin_cells"]


def moments_of_inertia(scene: Scene) -> np.ndarray:
    """(N,) I = q m (d/2)^2 of every disk (m d^2 units)."""
    return scene.inertia * scene.disk_masses * (0.5 * scene.disk_diameters) ** 2


def peculiar_velocities(state) -> np.ndarray:
    """(R, N, 2) host float64 velocities of a batched state relative to the streaming
    profile gamma (y - L/2) e_x of a sheared scene (positions wrapped, as after every
    chunk); the velocities themselves at rest."""
    vel = np.asarray(state.velocity, np.float64)
    if state.shear_speed is None:
        return vel
    box = np.asarray(state.box_length, np.float64)[:, None]
    gamma = np.asarray(state.shear_speed, np.float64)[:, None] / box
    vel = vel.copy()
    vel[..., 0] -= streaming_velocity(np.asarray(state.position, np.float64)[..., 1], gamma, box)
    return vel


def energies(state, inertia_q=None):
    """(translational, rotational) kinetic energy of every replica of a batched
    state, host float64 (R,) each: sum m |v|^2 / 2 and sum I omega^2 / 2 (zero
    for smooth disks).  Masses and radii come from the state (1 and 1/2 for unit
    disks), q from the law's parameters.  Under shear the translational energy is
    that of the peculiar velocities, v - gamma (y - L/2) e_x (positions wrapped,
    as after every chunk)."""
    vel = peculiar_velocities(state)
    speed_sq = np.sum(vel**2, axis=-1)                         # (R, N)
    inv_mass = None if state.inv_mass is None else np.asarray(state.inv_mass, np.float64)
    mass = 1.0 if inv_mass is None else 1.0 / inv_mass
    translational = 0.5 * np.sum(mass * speed_sq, axis=-1)
    if state.angular_velocity is None:
        return translational, np.zeros_like(translational)
    q = np.asarray(state.law.inertia, np.float64)[:, None]
    radius = 0.5 if state.radius is None else np.asarray(state.radius, np.float64)
    omega = np.asarray(state.angular_velocity, np.float64)
    rotational = 0.5 * np.sum(q * mass * radius**2 * omega**2, axis=-1)
    return translational, rotational


def isokinetic(state, psi_target, cells=None):
    """The isokinetic thermostat of a sheared scene, between chunks: every healthy
    replica's peculiar velocities c = v - gamma (y - L/2) e_x rescaled so that its
    psi = sum m |c|^2 / (2N) is ``psi_target`` (R,), the streaming profile kept,
    and its events predicted afresh (every replica's first prediction again).
    Exact for the dynamics of each chunk; what it removes is the chunk's viscous
    heating.  One compiled call (a chunk of a strongly sheared gas is a few collisions per replica, so
    the host work per chunk is what a thermostatted run costs).  ``cells``: the scene's
    :class:`jaxdem.cells.CellGrid` (None: all pairs), whose tables are rebuilt too."""
    replicas, n = state.position.shape[:2]
    rows = n if cells is None else cells.candidates
    return _isokinetic(state, jnp.asarray(psi_target, jnp.float64),
                       max(1, min(replicas, 2**20 // (n * rows))), cells)


@functools.partial(jax.jit, static_argnames=("batch_size", "cells"))
def _isokinetic(state, psi_target, batch_size, cells=None):
    n = state.position.shape[1]
    wide = jnp.float64
    box = state.box_length.astype(wide)[:, None]
    gamma = state.shear_speed.astype(wide)[:, None] / box
    stream = streaming_velocity(state.position[..., 1].astype(wide), gamma, box)
    cx = state.velocity[..., 0].astype(wide) - stream
    cy = state.velocity[..., 1].astype(wide)
    mass = 1.0 if state.inv_mass is None else 1.0 / state.inv_mass.astype(wide)
    psi = jnp.sum(mass * (cx * cx + cy * cy), axis=1) / (2.0 * n)
    healthy = state.status == 0
    scale = jnp.sqrt(psi_target / psi)
    scale = jnp.where(healthy & jnp.isfinite(scale), scale, 1.0)[:, None]
    velocity = jnp.stack([cx * scale + stream, cy * scale], axis=-1).astype(state.velocity.dtype)
    fresh = _predict_ensemble(state.position, velocity, state.box_length, state.overlap_tol_sq,
                              state.radius, state.shear_speed, batch_size, state.image_offset,
                              cells=cells)
    keep = lambda new, old: jnp.where(healthy.reshape((-1,) + (1,) * (new.ndim - 1)), new, old)
    grid = {} if cells is None else dict(
        cell_members=keep(fresh.cell_members, state.cell_members),
        cell_slot=keep(fresh.cell_slot, state.cell_slot))
    return state._replace(
        velocity=keep(velocity, state.velocity),
        event_time=keep(fresh.event_time, state.event_time),
        event_partner=keep(fresh.event_partner, state.event_partner),
        event_stamp=keep(fresh.event_stamp, state.event_stamp),
        collision_count=keep(fresh.collision_count, state.collision_count), **grid)


def rebin_cells(scene: Scene, state):
    """A batched state of a cells scene re-binned on ``scene``'s grid (e.g. with a
    larger ``cell_capacity`` after ``Status.CELL_OVERFLOW``): every disk's entry
    predicted afresh from its position and velocity (collision counts back to 0,
    which every new stamp refers to), everything else kept; a replica flagged
    CELL_OVERFLOW is OK again, and every OK or re-binned replica is flagged
    CELL_OVERFLOW where the new grid overflows (a replica OK on a grid binned event by
    event can overflow a smaller one binned afresh, or even a larger one below the
    packing bound: its status once stayed OK there, a disk silently dropped from the
    table).  Exact: the dynamics continue from the same positions and velocities."""
    if not scene.cells:
        raise ValueError("rebin_cells needs a scene with neighbours='cells'")
    replicas, n = state.position.shape[:2]
    fresh = _predict_ensemble(state.position, state.velocity, state.box_length,
                              state.overlap_tol_sq, state.radius, state.shear_speed,
                              max(1, min(replicas, 2**20 // (n * scene.cell_grid.candidates))),
                              state.image_offset, cells=scene.cell_grid)
    old = np.asarray(state.status)
    rebinned = (old == Status.CELL_OVERFLOW) | (old == Status.OK)
    status = np.where(rebinned, np.asarray(fresh.status), old)
    return state._replace(
        event_time=fresh.event_time, event_partner=fresh.event_partner,
        event_stamp=fresh.event_stamp, collision_count=fresh.collision_count,
        cell_members=fresh.cell_members, cell_slot=fresh.cell_slot,
        status=jnp.asarray(status, state.status.dtype))


def disk_velocities(scene: Scene, rng) -> np.ndarray:
    """Hunt's velocities (:func:`jaxdem.initial.hunt_velocities`); for disks of
    their own masses divided by sqrt(m), the centre-of-mass velocity removed,
    rescaled to the same sum m |v|^2 as Hunt's."""
    vel = hunt_velocities(scene.n_disks, rng)
    if not scene.sized:
        return vel
    mass = scene.disk_masses[:, None]
    target = np.sum(vel**2)
    vel = vel / np.sqrt(mass)
    vel = vel - np.sum(mass * vel, axis=0) / np.sum(mass)
    return vel * np.sqrt(target / np.sum(mass * vel**2))


def _spins(scene: Scene, vel_all, seed):
    """Maxwellian angular velocities with sum I omega^2 = spin_ratio x sum m |v|^2 / 2
    exactly (psi_rot = spin_ratio x psi), from their own random stream."""
    replicas, n = vel_all.shape[:2]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5917]))
    inertia = moments_of_inertia(scene)
    omega = rng.standard_normal((replicas, n)) / np.sqrt(inertia)
    psi = 0.5 * np.sum(scene.disk_masses[None, :, None] * vel_all**2, axis=(1, 2)) / n
    now = np.sum(inertia * omega**2, axis=1) / n
    return omega * np.sqrt(scene.spin_ratio * psi / now)[:, None]


def law_params(scene: Scene, sqrt_psi) -> LawParams:
    """The traced law parameters of replicas whose velocity units are ``sqrt_psi``
    (R,): speeds and times given in the scene's sqrt(psi_0), d/sqrt(psi_0) units
    converted to each replica's own (jaxdem.law.Granular)."""
    dtype = jnp.dtype(scene.dtype)
    sqrt_psi = np.asarray(sqrt_psi, np.float64)
    full = lambda v: jnp.asarray(np.broadcast_to(v, sqrt_psi.shape), dtype)
    rough = {}
    if scene.rough:
        beta = scene.beta0 if scene.friction is not None else scene.roughness
        rough = dict(roughness=full(beta), inertia=full(scene.inertia),
                     friction=full(scene.friction) if scene.friction is not None else None)
    return LawParams(restitution=full(scene.restitution),
                     threshold=full((scene.restitution_threshold or 0.0) * sqrt_psi),
                     contact_time=full((scene.tc or 0.0) / sqrt_psi), **rough)


def wall_params(scene: Scene, sqrt_psi) -> np.ndarray:
    """(R, 7) the traced wall numbers of a channel scene (``EngineState.walls``):
    restitution e_w, roughness beta_w, the top wall's speed U/2, gravity g,
    the restitution threshold (the scene's, which wall contacts share), and
    the bumps' spacing and radius (bumpy walls; 0 else); (R, 9) with a vibrating
    floor, its amplitude A and angular frequency omega = 2 pi F last,
    converted from sqrt(psi_0) and psi_0/d to each replica's own units
    (velocity unit ``sqrt_psi`` (R,), lengths in d)."""
    sqrt_psi = np.asarray(sqrt_psi, np.float64)
    columns = [np.full_like(sqrt_psi, scene.wall_restitution),
               np.full_like(sqrt_psi, scene.wall_roughness),
               0.5 * scene.wall_speed * sqrt_psi, scene.gravity * sqrt_psi ** 2,
               (scene.restitution_threshold or 0.0) * sqrt_psi,
               np.full_like(sqrt_psi, scene.bump_spacing),
               np.full_like(sqrt_psi, 0.5 * scene.bump_diameter)]
    if scene.vibrated:
        # and (R, 9) with a vibrating floor: its amplitude A (d) and omega = 2 pi F
        columns += [np.full_like(sqrt_psi, scene.wall_amplitude),
                    2.0 * np.pi * scene.wall_frequency * sqrt_psi]
    return np.stack(columns, axis=-1)


def collisions_per_replica(scene: Scene, collisions_per_particle: float) -> int:
    """Collisions one replica performs for ``collisions_per_particle`` (= 2 C / N)."""
    return int(round(collisions_per_particle * scene.n_disks / 2.0))


def initial_ensemble(scene: Scene, replicas: int, seed: int = 0, positions=None):
    """Batched initial state of ``replicas`` independent replicas.

    ``positions``: optional user positions, shape (N, 2) shared by all replicas
    or (R, N, 2); validated (inside [0, L), no overlap) before anything runs.
    Velocities are always Hunt's (see :func:`jaxdem.initial.hunt_velocities`).
    Returns ``(state, velocities0)`` with NumPy float64 initial velocities (in a
    sheared scene the peculiar ones: the state holds them plus the streaming profile).
    """
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    n, L = scene.n_disks, scene.box_length
    bumps = ((scene.bump_spacing, 0.5 * scene.bump_diameter) if scene.bumpy
             else None)
    if positions is not None:
        positions = np.asarray(positions, dtype=np.float64)
        given = positions.shape                 # as the user gave them, for the message
        if positions.ndim == 2:
            positions = np.broadcast_to(positions, (replicas,) + positions.shape)
        if positions.shape != (replicas, n, 2):
            raise ValueError(
                f"positions must have shape ({n}, 2) or ({replicas}, {n}, 2), got {given}")
        positions = np.stack([validate_positions(p, L, scene.tolerance, scene.disk_diameters,
                                                 walls=scene.walled, bumps=bumps,
                                                 floor=scene.wall_amplitude)
                              for p in positions])
    streams = np.random.SeedSequence(int(seed)).spawn(replicas)
    pos_all = np.empty((replicas, n, 2))
    vel_all = np.empty((replicas, n, 2))
    for r, stream in enumerate(streams):
        rng = np.random.default_rng(stream)
        vel_all[r] = disk_velocities(scene, rng)
        pos_all[r] = positions[r] if positions is not None else initial_positions(
            n, L, rng, scene.disk_diameters if scene.sized else None, walls=scene.walled,
            clearance=0.5 * scene.bump_diameter if bumps else 2.0 * scene.wall_amplitude)
    dtype = jnp.dtype(scene.dtype)
    mass = scene.disk_masses[None, :, None]
    sqrt_psi = np.sqrt(np.sum(mass * vel_all**2, axis=(1, 2)) / (2.0 * n))
    shear_speed = None
    peculiar = vel_all
    if scene.shear_rate:
        # gamma in each replica's own unit (sqrt(psi_0)/d), and the disks start on the
        # streaming profile u_x = gamma (y - L/2) with Hunt's peculiar velocities
        gamma = scene.shear_rate * sqrt_psi
        peculiar = vel_all.copy()
        vel_all[:, :, 0] += streaming_velocity(pos_all[:, :, 1], gamma[:, None], L)
        shear_speed = jnp.asarray(gamma * L, dtype)
    box = jnp.full((replicas,), L, dtype)
    tol_sq = jnp.full((replicas,), overlap_tol_sq(scene), dtype)
    # replicas in batches of ~2^20 / N^2 (each replica's rows are themselves
    # computed in batches of ~2^20 pair slots: memory stays O(N) per replica)
    radius = None
    if scene.sized:
        radius = jnp.asarray(np.broadcast_to(0.5 * scene.disk_diameters, (replicas, n)), dtype)
    state = _predict_ensemble(jnp.asarray(pos_all, dtype), jnp.asarray(vel_all, dtype), box,
                              tol_sq, radius, shear_speed,
                              batch_size=max(1, min(replicas, 2**20 // (
                                  n * (scene.cell_grid.candidates if scene.cells else n)))),
                              boundary=boundary_for(scene) if scene.walled else None,
                              cells=scene.cell_grid,
                              walls=jnp.asarray(wall_params(scene, sqrt_psi), dtype)
                              if scene.walled else None)
    if scene.sized:
        state = state._replace(inv_mass=jnp.asarray(
            np.broadcast_to(1.0 / scene.disk_masses, (replicas, n)), dtype))
    if scene.thermal:
        state = state._replace(thermal=_initial_thermal(scene, pos_all, peculiar, seed, dtype))
    if scene.diffusion:
        # sample interval in each replica's own time unit: t_sim = t / psi_sim^(1/2)
        interval = jnp.asarray(scene.sample_time / sqrt_psi, dtype)
        origins = min(scene.diffusion_origins, scene.diffusion_lags)
        state = state._replace(diffusion=jax.vmap(
            lambda dt: _diffusion.initial_state(n, scene.diffusion_lags, origins, dt, dtype,
                                                bool(scene.shear_rate)))(
                interval))
    if scene.transport:
        interval = np.asarray(scene.sample_time / sqrt_psi)
        origins = min(scene.diffusion_origins, scene.diffusion_lags)
        state = state._replace(transport=jax.vmap(
            lambda dt: _transport.initial_state(scene.diffusion_lags, origins, dt, dtype))(
                jnp.asarray(interval, dtype)))
    if scene.profiles:
        state = state._replace(profiles=jax.vmap(lambda dt: _profiles.initial_state(dt, dtype))(
            jnp.asarray(scene.sample_time / sqrt_psi, dtype)))
    if scene.speed_bins:
        state = state._replace(speed_bin_width=jnp.asarray(bin_width(scene.speed_bins, sqrt_psi),
                                                           dtype))
    if scene.rough:
        state = state._replace(angular_velocity=jnp.asarray(_spins(scene, peculiar, seed), dtype))
    if scene.cooling:
        state = state._replace(tracer=start_tracer(state))
    if scene.dissipative:
        state = state._replace(law=law_params(scene, sqrt_psi))
    if scene.tracks_energy:
        translational, rotational = energies(state)
        state = state._replace(kinetic_energy=jnp.asarray(translational + rotational,
                                                          jnp.float64))
        if scene.rough:
            state = state._replace(rotational_energy=jnp.asarray(rotational, jnp.float64))
    return state, peculiar


@functools.partial(jax.jit, static_argnames=("batch_size", "boundary", "cells"))
def _predict_ensemble(positions, velocities, box, tol_sq, radius, shear_speed, batch_size,
                      image_offset=None, boundary=None, walls=None, cells=None):
    """Every replica's predictions from scratch; jitted at module level so repeated
    ``simulate`` calls with the same shapes reuse one compilation.  ``shear_speed``
    (R,) gamma L of a sheared scene and ``image_offset`` (R,) its offsets (None:
    0, a new start), None at rest; ``boundary`` a channel's (None: the periodic or
    sheared box) with its (R, 5) ``walls``; ``cells`` a periodic box's static
    :class:`jaxdem.cells.CellGrid` (None: all pairs)."""
    if shear_speed is not None and image_offset is None:
        image_offset = jnp.zeros_like(shear_speed)

    def one(a):
        position, velocity, box_length, tol, radius, speed, offset, wall = a
        if boundary is not None:
            return predict_all(position, velocity, box_length, tol, boundary=boundary,
                               radius=radius, walls=wall, cells=cells)
        sheared = {} if speed is None else dict(boundary=LEES_EDWARDS, image_offset=offset,
                                                 shear_speed=speed)
        return predict_all(position, velocity, box_length, tol, radius=radius, cells=cells,
                           **sheared)

    return jax.lax.map(one, (positions, velocities, box, tol_sq, radius, shear_speed,
                             image_offset, walls), batch_size=batch_size)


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
    channels = len(scene.channel_sigma)
    # phi = theta - (coordinate along the channel's gradient)/L: y, or x (gradient_axis)
    along = np.array([1 if axis == "y" else 0 for axis in scene.channel_axes])
    deviation = theta[:, :, None] - positions[:, :, along] / L
    sqrt_psi = np.sqrt(np.sum(velocities**2, axis=(1, 2)) / (2.0 * n))
    with np.errstate(divide="ignore"):
        inv_sigma = 1.0 / np.asarray(scene.channel_sigma)
    rate = sqrt_psi[:, None] * inv_sigma[None, :]
    nusselt = inv_mean_speed = None
    if scene.nusselt is not None:
        # C_bar = (pi psi / 2)^(1/2) (eq. 8) in each replica's own units
        nusselt = jnp.asarray(np.broadcast_to(scene.nusselt, (replicas, 2)), dtype)
        inv_mean_speed = jnp.asarray(1.0 / np.sqrt(0.5 * np.pi * sqrt_psi**2), dtype)
    heating = None
    if scene.heat_capacity is not None:
        # theta per unit of kinetic energy lost, per disk of the pair: 1/(2 c* psi_0)
        heating = jnp.asarray(1.0 / (2.0 * scene.heat_capacity * sqrt_psi**2), dtype)
    modes = {}
    if scene.biot is not None:
        # two modes per channel (thermal.two_node_modes); both nodes start at theta,
        # i.e. phi = (phi0, phi0) = phi0 sum_i b_i v_i: mode i starts at phi0 b_i
        rates, scale, weight = _thermal_modes.two_node_modes(*scene.biot)
        with np.errstate(invalid="ignore"):
            rate = np.repeat(rate, 2, axis=1) * np.tile(rates, channels)[None, :]
        # sigma = 0 with a zero rate (the core at Bi = inf, the inert mode at Bi = 0):
        # inf x 0, a mode that never exchanges
        rate = np.where(np.isnan(rate), 0.0, rate)
        scale, weight = np.tile(scale, channels), np.tile(weight, channels)
        deviation = np.repeat(deviation, 2, axis=2) * scale[None, None, :]
        modes = dict(mode_scale=jnp.asarray(np.broadcast_to(scale, (replicas, scale.size)),
                                            dtype),
                     mode_weight=jnp.asarray(np.broadcast_to(weight, (replicas, weight.size)),
                                             dtype))
    if scene.wall_temperatures is not None:
        modes["walls"] = jnp.asarray(np.broadcast_to(
            (scene.wall_conductance,) + scene.wall_temperatures, (replicas, 3)), dtype)
    return ThermalState(
        heating=heating, **modes,
        deviation=jnp.asarray(deviation, dtype),
        age=jnp.zeros((replicas, n), dtype),
        rate=jnp.asarray(rate, dtype),
        # only scenes with slices carry the slice spacing
        slice_spacing=jnp.full((replicas,), L / scene.slices, dtype) if scene.slices else None,
        nusselt=nusselt, inv_mean_speed=inv_mean_speed, **_contact(scene, sqrt_psi, dtype),
    )


def _contact(scene, sqrt_psi, dtype):
    """Contact conduction's (X, p) and 1/<g_n> = 1/sqrt(pi psi) per replica."""
    if scene.contact_conductance is None:
        return {}
    replicas = len(sqrt_psi)
    return {"contact": jnp.asarray(np.broadcast_to(scene.contact_conductance, (replicas, 2)),
                                   dtype),
            "inv_impact_speed": jnp.asarray(1.0 / (np.sqrt(np.pi) * sqrt_psi), dtype)}
