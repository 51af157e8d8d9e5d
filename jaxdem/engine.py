"""Event-driven hard-disk dynamics: ``init_state`` / ``run_chunk`` (one replica) and
``run_chunk_batched`` (R replicas at once, the fast path ``vmap`` dispatches to).

Contract
--------
* ``init_state(scene, positions, velocities)`` builds an :class:`EngineState`
  (a pytree of fixed-shape arrays, O(N) memory) with every disk's next event
  predicted.  ``run_chunk(scene)`` returns a pure function
  ``chunk(state, n_collisions, max_events) -> (state, ChunkTally)`` that
  advances the replica until it has performed ``n_collisions`` collisions (or
  flagged itself), inside one ``lax.while_loop``.  Batching over replicas is the
  caller's: ``jax.jit(jax.vmap(chunk, in_axes=(0, None, None)))``.  Under
  ``vmap`` the chunk of a dynamics-only scene dispatches (``custom_vmap``) to
  :func:`run_chunk_batched`, the same algorithm written on particle-major,
  replica-minor arrays; it performs the same events in the same order (tested
  collision by collision in ``tests/test_fast_paths.py``); thermal channels,
  speed bins and the periodic images of diffusion scenes ride along.
  ``run_sampled(scene)`` (diffusion scenes: advance by sample intervals of
  simulated time, correlate at each sample) dispatches the same way; in the
  batched loop a replica idles once its next event lies past its sample time
  until the whole tile has got there, then all take the sample together.
* Exactness: collisions happen in time order and none is missed on any box with
  L > 2 d (the scene enforces it), including dilute boxes where flights exceed
  L/2 (periodic images are handled by *horizon* events, see below).
* Round-off: the single-replica loop stores event times relative to the
  replica's current time (all are shifted by the event interval at every
  event), so no absolute clock ever grows; the batched path keeps a clock that
  is reset every ``_REBASE_EVERY`` events (see there).  Pairs found overlapping
  and approaching collide at once, overlapping and receding ones are left to
  separate -- neither tunnels nor sticks.
* Per event the work is O(N): one argmin over the event array and two "rows"
  of N pair predictions (the two disks whose trajectories changed).  Nothing
  N x N is carried, and nobody else's entry is touched (see Algorithm).

Algorithm
---------
Each disk k holds one prediction: ``event_time[k]`` (time from now),
``event_partner[k]`` and ``event_stamp[k]`` (the partner's collision count when
predicted, or -1 for a horizon event).  The smallest entry is popped:

* if its stamp equals the partner's current collision count, neither disk's
  trajectory changed since the prediction, and it is a real collision;
* otherwise it is stale (the partner collided meanwhile) or a horizon.

Either way the rows of the popped disk and of its partner are recomputed at
the current time; a real collision
first updates the two velocities.  Each recomputed row's minimum *replaces*
that disk's entry; no other entry is changed.  Invariant: for every pair
(a, b), the entry of a or of b is <= the pair's true next contact time.  The
last row recomputed among a, b was computed with both current trajectories
and its minimum bounds that pair's contact (exactly, or by the horizon below),
and that entry is only replaced by a recomputation of the same row.  The
popped entry is the global minimum, hence <= the true next collision; a valid
entry is a real collision, hence it *is* the true next collision.  (A former
version also lowered every other disk's entry with the two new rows; it is
not needed for the invariant, costs a dense pass per event and left more
stale entries: 1.36 -> 1.23 events per collision at N = 64, nu = 0.6.)

Periodic images (horizons): a pair's prediction uses the minimum image r
(|r_c| <= L/2).  Any other image must first close a gap of at least
L - 1 - sign(v_c) r_c >= L/2 - 1 along some axis c, so it cannot touch before
tau_safe = min_c (L - 1 - sign(v_c) r_c) / |v_c|.  A minimum-image collision
predicted before tau_safe is exact; otherwise the pair contributes a horizon
event at tau_safe, where the row is recomputed with the then-nearest image.
A row's entries are computed with one division per pair (``_row_times``),
and whether the row's minimum is a collision or a horizon travels in the
lowest mantissa bit of the time (clear: collision), which rounds the event
time down by at most one ulp.

Row horizons (``Scene.horizons``): alternatively a row has one horizon,
(L/2 - 1) / (|v_k|_inf + V) with V a bound on every disk's |v|_inf (exact at
the start of each chunk or sample interval, raised by each collision's new
velocities; :func:`_row_horizon`).  It is never later than any pair's tau_safe,
so the invariant holds, and a row is then only contact times
(:func:`_row_contacts`, ~40 % cheaper).  Contact times are the same
bit for bit; only horizon events differ: in dense boxes there are hardly any
more (1.230 against 1.235 events per collision at N = 64, nu = 0.6), in dilute
and small ones many more (1.48 -> 1.77 at nu = 0.1), so ``"auto"`` takes row
horizons when (L/2 - 1) >= 8 mean free paths.  Initial predictions are always
per pair (either kind satisfies the invariant, so they mix safely).

Batched layout (``run_chunk_batched``)
-------------------------------------
Arrays are (field, N, R): particles major, replicas minor, so every row
operation and every reduction over particles is a vector operation over the
replica axis.  Inside a chunk each disk's position is kept as its
extrapolation to the last clock reset, x0 = x(t) - v t, so a row reads
x_j(t) - x_k(t) = (x0_j - x0_k) + (v_j - v_k) t and nobody is moved per event;
a collision changes x0 of its two disks only (x0 -= dv t).  Every
``_REBASE_EVERY`` events all positions are advanced and wrapped and the clock
reset, which keeps clocks and unwrapped positions small (float32 included).
Per event: an argmin over the event times, two gathers, one scatter of the two
disks' new state, the (2, N, R) row pass, its argmin, one scatter of the two
new entries.  Replicas that are done (or flagged) idle masked until the slowest
replica of their tile is done; large ensembles are processed in tiles of
about ``_TILE_ELEMENTS / N`` replicas so that a tile's arrays stay in cache.

Performance notes (2-core Xeon with AVX-512, XLA:CPU; N = 64, nu = 0.6, 64
replicas, float64, collisions/s on one pinned core unless said;
``scripts/profile_engine.py`` prints the per-kernel table)
--------------------------------------------------------------------------------
* former loop under ``vmap`` (min-update, ``jnp.argmin``, (N, 2) pair
  arithmetic): 2.0e5.  ``jnp.argmin`` -> min + index-of-min (a variadic
  reduction is ~7x slower than two plain ones on XLA:CPU): 2.3e5.  No
  min-update (1.36 -> 1.23 events per collision): 2.6e5.
* rows written per component (a reduction over a size-2 axis is a kernel of
  its own), one division per pair, every quotient and square root with a
  single consumer (otherwise XLA splits the row into several loops): 8.8e5
  for the same loop under ``vmap``.
* the (field, N, R) layout with per-disk clocks (no per-event move or wrap of
  all disks), packed gathers and scatters of the two disks, the per-replica
  arithmetic materialized before the row loop: 1.46e6; with 512-bit vectors
  (``compiler_options()``): 1.7e6.  The (2, N, R) row loop then takes ~5
  cycles per pair slot, about the throughput of one double-precision division
  plus one square root (the row's floor as written); the rest is ~25 small
  kernels (the two argmins' reductions, gathers, scatters) of ~0.5 us each.
  Both cores (``jaxdem.sharding``, two host devices, 1024 replicas): 3.0e6.
* A dense one-hot (masked-sum) update instead of gathers/scatters was measured
  slower under ``vmap`` (1.17e5 vs 1.45e5); in the batched layout a dense
  min-update pass over the event arrays cost 5-10 us per event (int/float
  mixed selects), more than the row itself.
* Tried and dropped (same machine, R = 256): a float32 screen of the row
  (float64 up to the discriminant, square root and division in float32, the
  contact/horizon choice decided without a square root, the exact float64
  time recomputed for the winner) ran no faster: the conversions and the extra
  float64 products cost what the cheaper division and root saved (105 us
  against 92 us per row pair in isolation).  Switching off XLA's YNNPACK
  reductions (``--xla_cpu_experimental_ynn_fusion_type=``) made the argmins
  slower (1.22e6 against 1.38e6).  Tiles of 8 192 to 16 384 elements are level
  (1.35-1.39e6); 32 768 and 65 536 drop to 1.18e6 and 0.99e6 (cache).

Units: d = m = 1; velocities in the scene's unit (Hunt's u_m at start).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import diffusion as _diffusion
from . import thermal as _thermal
from .diffusion import DiffusionState, DiffusionTally
from .scene import Scene
from .thermal import ThermalState, ThermalTally

__all__ = [
    "EngineState",
    "ChunkTally",
    "Status",
    "init_state",
    "run_chunk",
    "run_chunk_batched",
    "run_sampled",
    "pair_prediction",
    "SpeedBins",
    "compiler_options",
]

class Status:
    """Per-replica status codes (int32).  Anything but OK excludes the replica from averages."""

    OK = 0
    OVERLAP = 1        # a pair closer than 1 - tolerance
    NON_FINITE = 2     # NaN/inf in an event time or a velocity update
    NO_EVENT = 3       # nothing will ever happen (e.g. all disks at relative rest)
    EVENT_BUDGET = 4   # too many non-collision events for the collisions asked for
    PADDING = 5        # not a replica: filler so the replica count divides a tile/device count

    NAMES = {0: "ok", 1: "overlap", 2: "non_finite", 3: "no_event", 4: "event_budget",
             5: "padding"}


class EngineState(NamedTuple):
    """Dynamic state of one replica (all times relative to the replica's present)."""

    position: jax.Array          # (N, 2) at the present time, in [0, L) after each chunk
    velocity: jax.Array          # (N, 2)
    box_length: jax.Array        # () traced, so changing nu does not recompile
    overlap_tol_sq: jax.Array    # () (1 - overlap tolerance)^2, traced for the same reason
    event_time: jax.Array        # (N,) time from now to disk k's predicted event
    event_partner: jax.Array     # (N,) int32
    event_stamp: jax.Array       # (N,) int32 partner's collision count at prediction, -1: horizon
    collision_count: jax.Array   # (N,) int32 collisions of each disk so far
    flight_age: jax.Array        # (N,) time since the disk's last collision (inf: none yet)
    status: jax.Array            # () int32, see Status
    thermal: ThermalState | None = None  # only in scenes with thermal channels
    diffusion: DiffusionState | None = None  # only in scenes that measure diffusion
    speed_bin_width: jax.Array | None = None  # () only in scenes with speed-binned flights


class SpeedBins(NamedTuple):
    """Completed free flights binned by speed (Hunt 1997, Fig. 6)."""

    flights: jax.Array   # (B,) int32 flights per speed bin (the last bin takes the overflow)
    time: jax.Array      # (B,) sum of flight durations l/C
    length: jax.Array    # (B,) sum of flight lengths l


class ChunkTally(NamedTuple):
    """What one chunk measured (reset at every chunk; the host sums chunks in float64)."""

    elapsed: jax.Array           # () time advanced in this chunk
    collisions: jax.Array        # () int32 real collisions
    events: jax.Array            # () int32 all popped events (collisions + stale + horizons)
    flight_length: jax.Array     # () sum of lengths of completed free flights
    flights: jax.Array           # () int32 completed free flights (both ends at collisions)
    virial: jax.Array            # () sum over collisions of |r_ij . dv| (collisional virial)
    min_separation_sq: jax.Array  # () smallest squared distance of a pair at contact, or of a
    #                               pair found closer than 1 - tolerance (which flags OVERLAP)
    last_pair: jax.Array         # (2,) int32 the last colliding pair (i < j), -1 if none
    thermal: ThermalTally | None = None
    diffusion: DiffusionTally | None = None
    speed_bins: SpeedBins | None = None


def _min_image(delta, box_length):
    return delta - box_length * jnp.round(delta / box_length)


def pair_prediction(delta, dvel, box_length):
    """Next event of pairs with displacements ``delta`` and relative velocities ``dvel``.

    Returns ``(tau, is_collision, dist_sq)``: time to the earliest contact of the
    minimum image if that precedes the pair's own horizon ``tau_safe`` (``is_collision``),
    otherwise ``tau_safe``; inf if neither ever happens.  Uses the root
    tau = (|r|^2 - 1) / (-b + sqrt(b^2 - |v|^2 (|r|^2 - 1))), b = r . v < 0, which
    has no cancellation for grazing pairs, with the discriminant evaluated as
    |v|^2 - (r x v)^2 (equal by Lagrange's identity, and free of the |r|^2-sized
    terms that cancel in the first form for distant pairs); overlapping
    approaching pairs get 0.
    The engine's rows use the same root with one horizon per row instead
    (:func:`_row_times`, never later than any pair's ``tau_safe``); this
    per-pair form is kept as the exact reference for tests and tools.
    """
    r = _min_image(delta, box_length)
    b = jnp.sum(r * dvel, axis=-1)
    dist_sq = jnp.sum(r * r, axis=-1)
    speed_sq = jnp.sum(dvel * dvel, axis=-1)
    excess = dist_sq - 1.0
    cross = r[..., 0] * dvel[..., 1] - r[..., 1] * dvel[..., 0]
    disc = speed_sq - cross * cross               # = b^2 - speed_sq excess, no r^2 terms
    hit = (b < 0) & (disc >= 0)
    root = excess / (-b + jnp.sqrt(jnp.where(hit, disc, 1.0)))
    tau_hit = jnp.where(hit, jnp.maximum(root, 0.0), jnp.inf)
    speed = jnp.abs(dvel)
    gap = box_length - 1.0 - jnp.sign(dvel) * r
    tau_axis = jnp.where(speed > 0, gap / jnp.where(speed > 0, speed, 1.0), jnp.inf)
    tau_safe = jnp.min(tau_axis, axis=-1)
    is_collision = tau_hit < tau_safe
    return jnp.where(is_collision, tau_hit, tau_safe), is_collision, dist_sq


def _pair_geometry(dx, dy, dvx, dvy, box_length, inv_box):
    """The minimum image r of x_j - x_k = (dx, dy) and what both row kinds need:
    (rx, ry, b = r . v, |r|^2, |r|^2 - 1, discriminant, hit = approaching and
    touching some time)."""
    rx = dx - box_length * jnp.round(dx * inv_box)
    ry = dy - box_length * jnp.round(dy * inv_box)
    b = rx * dvx + ry * dvy
    dist_sq = rx * rx + ry * ry
    speed_sq = dvx * dvx + dvy * dvy
    excess = dist_sq - 1.0
    # b^2 - |v|^2 (|r|^2 - 1) = |v|^2 - (r x v)^2 (Lagrange's identity): the right
    # side has no |r|^2-sized terms to cancel, so a pair predicted from a distance
    # r keeps an impact parameter good to ~ r eps, not r^2 eps.
    cross = rx * dvy - ry * dvx
    disc = speed_sq - cross * cross
    hit = (b < 0) & (disc >= 0)
    return rx, ry, b, dist_sq, excess, disc, hit


def _row_times(dx, dy, dvx, dvy, box_length, inv_box, tol_sq):
    """Next event of disk k with each disk j, from x_j - x_k = (dx, dy) (any image)
    and v_j - v_k = (dvx, dvy).  Elementwise; shared by both layouts.

    Returns the minimum image's contact time where it precedes the pair's
    horizon tau_safe, tau_safe otherwise (inf if the pair never moves apart or
    together: the disk itself), with the lowest mantissa bit clear for a contact
    and set for a finite horizon (see :func:`_is_collision`); for a pair closer than
    ``sqrt(tol_sq)`` (an overlap) its squared distance minus 2 (< 0).  Same root
    and horizon as :func:`pair_prediction`, with the two divisions of the
    horizon and the one of the root merged into one
    (tau_hit < tau_safe  <=>  num * den_safe < num_safe * q).  Every expensive
    intermediate has a single consumer: XLA:CPU then emits the row as one
    vectorized loop (a second use of a quotient splits it into two loops).
    """
    rx, ry, b, dist_sq, excess, disc, hit = _pair_geometry(dx, dy, dvx, dvy, box_length,
                                                           inv_box)
    q = jnp.sqrt(jnp.where(hit, disc, 1.0)) - b          # contact time = num / q
    num = jnp.where(excess > 0, excess, 0.0)
    # tau_safe = min_c gap_c / |v_c| = num_safe / den_safe (inf when v = 0)
    ax, ay = jnp.abs(dvx), jnp.abs(dvy)
    gap = box_length - 1.0
    gx = gap - jnp.where(dvx >= 0, rx, -rx)
    gy = gap - jnp.where(dvy >= 0, ry, -ry)
    bx, by = ax > 0, ay > 0
    both = bx & by
    num_safe = jnp.where(both, jnp.minimum(gx * ay, gy * ax),
                         jnp.where(bx, gx, jnp.where(by, gy, 1.0)))
    den_safe = jnp.where(both, ax * ay, jnp.where(bx, ax, ay))
    collides = hit & (num * den_safe < num_safe * q)
    den = jnp.where(collides, q, den_safe)
    t = jnp.where(collides, num, num_safe) / den
    # The flag, in the lowest mantissa bit, rounds both kinds of event down by at
    # most one ulp: clear for a contact (exact for round times; also inf), set for
    # a finite horizon.  One chain of integer operations on the quotient, because
    # a second consumer of a division makes XLA:CPU split the row into several
    # loops (measured 3.5x slower).
    int_type = jnp.int64 if t.dtype == jnp.float64 else jnp.int32
    horizon = (~collides & (den > 0)).astype(int_type)
    bits = jax.lax.bitcast_convert_type(t, int_type)
    t = jax.lax.bitcast_convert_type(((bits - horizon) | 1) - (1 - horizon), t.dtype)
    overlap = (excess < tol_sq - 1.0) & (dist_sq > 0)     # dist_sq = 0: the disk itself
    return jnp.where(overlap, excess - 1.0, t)


def _row_contacts(dx, dy, dvx, dvy, box_length, inv_box, tol_sq):
    """Minimum-image contact times of disk k with each disk j (inf: none), for rows
    whose horizon is one per row (:func:`_row_horizon`); overlaps as in
    :func:`_row_times`.  Same root, discriminant and overlap rule as
    :func:`_row_times`, so a contact time is bit-identical in both; without the
    per-pair horizon a row costs ~40 % less (N = 64, float64)."""
    _, _, b, dist_sq, excess, disc, hit = _pair_geometry(dx, dy, dvx, dvy, box_length, inv_box)
    # sqrt(disc) - b for a hit (b < 0), and >= 1 otherwise, so inf / q stays +inf
    q = jnp.sqrt(jnp.where(hit, disc, 1.0)) + jnp.abs(b)
    t = jnp.where(hit, jnp.where(excess > 0, excess, 0.0), jnp.inf) / q
    overlap = (excess < tol_sq - 1.0) & (dist_sq > 0)     # dist_sq = 0: the disk itself
    return jnp.where(overlap, excess - 1.0, t)


def _row_horizon(box_length, speed_k, speed_max):
    """One horizon for disk k's whole row: no image but the minimum one of any pair
    (k, j) can touch before (L/2 - 1) / (|v_k|_inf + max_j |v_j|_inf).

    Any other image of j lies at least L/2 away from k along some axis c (the
    minimum image has |r_c| <= L/2) and must close to 1 along it, at a speed
    |v_j,c - v_k,c| <= |v_k|_inf + max_j |v_j|_inf.  It is never later than the
    per-pair tau_safe of :func:`_row_times`, so it costs extra horizon events
    when flights are long compared with L (dilute or tiny boxes) and almost
    none in dense ones.  inf when every disk is at rest.
    """
    return (0.5 * box_length - 1.0) / (speed_k + speed_max)


def _entry_with_row_horizon(t_min, horizon):
    """(time, is_collision) of a row from its earliest contact and its horizon
    (a NaN contact time stays NaN, so the replica is flagged as in a per-pair row)."""
    collision = (t_min >= 0) & (t_min < horizon)
    return jnp.where((t_min < horizon) | jnp.isnan(t_min), t_min, horizon), collision


def _is_collision(t):
    """Whether a time from :func:`_row_times` is a contact (not a horizon, inf or overlap)."""
    int_type = jnp.int64 if t.dtype == jnp.float64 else jnp.int32
    return (t >= 0) & (t < jnp.inf) & ((jax.lax.bitcast_convert_type(t, int_type) & 1) == 0)


def _argmin(a):
    """First index of the minimum of a 1-D array: a min and an index-min reduction,
    ~7x faster on XLA:CPU than ``jnp.argmin``'s variadic reduction (same result)."""
    m = jnp.min(a)
    index = jnp.min(jnp.where(a == m, jnp.arange(a.shape[0], dtype=jnp.int32), a.shape[0]))
    return jnp.minimum(index, a.shape[0] - 1)        # NaN everywhere: 0 -> last


def _own_entry(position, velocity, k, box_length, tol_sq, speed_bound=None):
    """Disk k's next event from its row: (time, partner, is_collision).

    A time < 0 marks an overlap in the row (see :func:`_row_times`).  Given
    ``speed_bound`` (>= every |v_j|_inf) the row has one horizon
    (:func:`_row_horizon`) instead of one per pair.
    """
    delta = position - position[k]
    dvel = velocity - velocity[k]
    if speed_bound is not None:
        s = _row_contacts(delta[:, 0], delta[:, 1], dvel[:, 0], dvel[:, 1], box_length,
                          1.0 / box_length, tol_sq)
        m = _argmin(s)
        horizon = _row_horizon(box_length, jnp.max(jnp.abs(velocity[k])), speed_bound)
        time, collision = _entry_with_row_horizon(s[m], horizon)
        return time, m, collision
    s = _row_times(delta[:, 0], delta[:, 1], dvel[:, 0], dvel[:, 1], box_length,
                   1.0 / box_length, tol_sq)
    m = _argmin(s)
    return s[m], m, _is_collision(s[m])


def init_state(scene: Scene, positions, velocities) -> EngineState:
    """Build the state of one replica and predict every disk's first event (O(N^2) once)."""
    dtype = jnp.dtype(scene.dtype)
    n = scene.n_disks
    position = jnp.asarray(positions, dtype=dtype)
    velocity = jnp.asarray(velocities, dtype=dtype)
    if position.shape != (n, 2) or velocity.shape != (n, 2):
        raise ValueError(
            f"positions and velocities must have shape ({n}, 2), got "
            f"{position.shape} and {velocity.shape}")
    box_length = jnp.asarray(scene.box_length, dtype=dtype)
    return _predict_all(position, velocity, box_length, overlap_tol_sq(scene))


def overlap_tol_sq(scene: Scene) -> float:
    """(1 - overlap tolerance)^2 of ``scene``, as ``EngineState.overlap_tol_sq`` holds it."""
    return (1.0 - scene.tolerance) ** 2


@jax.jit
def _predict_all(position, velocity, box_length, overlap_tol_sq):
    """Every disk's own entry (overlaps are left to the first event to flag)."""
    n = position.shape[0]
    time, partner, collision = jax.vmap(
        lambda k: _own_entry(position, velocity, k, box_length, 0.0))(jnp.arange(n))
    zeros = jnp.zeros(n, jnp.int32)
    return EngineState(
        position=position,
        velocity=velocity,
        box_length=box_length,
        overlap_tol_sq=jnp.asarray(overlap_tol_sq, position.dtype),
        event_time=time,
        event_partner=partner.astype(jnp.int32),
        event_stamp=jnp.where(collision, zeros, -1).astype(jnp.int32),
        collision_count=zeros,
        flight_age=jnp.full(n, jnp.inf, position.dtype),
        status=jnp.asarray(Status.OK, jnp.int32),
    )


def _empty_tally(state: EngineState, slices: bool, speed_bins: int, lags: int):
    dtype = state.position.dtype
    zero = jnp.zeros((), dtype)
    izero = jnp.zeros((), jnp.int32)
    thermal = diffusion = bins = None
    if state.thermal is not None:
        channels = jnp.zeros(state.thermal.rate.shape, dtype)
        thermal = ThermalTally(flux=channels, slices=channels if slices else None)
    if state.diffusion is not None:
        diffusion = _diffusion.empty_tally(lags, dtype)
    if speed_bins:
        bins = SpeedBins(flights=jnp.zeros(speed_bins, jnp.int32),
                         time=jnp.zeros(speed_bins, dtype), length=jnp.zeros(speed_bins, dtype))
    return ChunkTally(
        elapsed=zero, collisions=izero, events=izero, flight_length=zero, flights=izero,
        virial=zero, min_separation_sq=jnp.asarray(jnp.inf, dtype),
        last_pair=jnp.full((2,), -1, jnp.int32), thermal=thermal, diffusion=diffusion,
        speed_bins=bins)


def _wrap(position, box_length):
    return position - box_length * jnp.floor(position / box_length)


def _move(state: EngineState, dt):
    """Positions after a drift of ``dt`` (wrapped), and the diffusion images they crossed."""
    moved = state.position + state.velocity * dt
    if state.diffusion is None:
        return _wrap(moved, state.box_length), None
    shift = jnp.floor(moved / state.box_length)
    diffusion = state.diffusion._replace(image=state.diffusion.image + shift.astype(jnp.int32))
    return moved - state.box_length * shift, diffusion


def _drift(state: EngineState, tally: ChunkTally, dt):
    """Advance every disk by ``dt`` with no event (to a sample or chunk end time)."""
    position, diffusion = _move(state, dt)
    thermal = state.thermal
    if thermal is not None:
        thermal = thermal._replace(age=thermal.age + dt)
    state = state._replace(position=position, event_time=state.event_time - dt,
                           flight_age=state.flight_age + dt, thermal=thermal,
                           diffusion=diffusion)
    return state, tally._replace(elapsed=tally.elapsed + dt)


def _event(row_horizon: bool, state: EngineState, tally: ChunkTally, speed_bound=None):
    """Pop the earliest event, apply it if it is a real collision, re-predict."""
    tol_sq = state.overlap_tol_sq
    L = state.box_length
    k = _argmin(state.event_time)
    dt = state.event_time[k]
    p = state.event_partner[k]
    valid = (state.event_stamp[k] >= 0) & (state.event_stamp[k] == state.collision_count[p])

    position, diffusion = _move(state, dt)
    event_time = state.event_time - dt
    flight_age = state.flight_age + dt

    # Thermal channels: close the two disks' flights (their velocities may change now).
    thermal, thermal_tally = state.thermal, tally.thermal
    if thermal is not None:
        # If p == k (a row with no event at all) close another disk's flight
        # instead (closing a flight at any time is exact), never the same one twice.
        pair_idx = jnp.stack([k, jnp.where(p == k, (k + 1) % state.position.shape[0], p)])
        deviation, thermal_tally = _thermal.close_flights(
            thermal, thermal_tally, thermal.deviation[pair_idx], (thermal.age + dt)[pair_idx],
            state.velocity[pair_idx, 1], position[pair_idx, 1], 1.0 / L)
        thermal = thermal._replace(deviation=thermal.deviation.at[pair_idx].set(deviation),
                                   age=(thermal.age + dt).at[pair_idx].set(0.0))

    # Elastic collision along the line of centres of the image in contact; using
    # |r|^2 (not d^2) makes momentum and energy conservation exact for any r.
    # Done in float64 whatever the scene's dtype (a no-op in float64 scenes): the
    # same update in float32 drifts the energy by +3.4e-10 per collision, in
    # float64 and rounded once it is a random walk of ~1e-11 (N = 64, nu = 0.3).
    r = _min_image(position[p] - position[k], L)
    wide = jnp.float64
    v_k, v_p = state.velocity[k].astype(wide), state.velocity[p].astype(wide)
    r_wide = r.astype(wide)
    b_wide = jnp.dot(r_wide, v_p - v_k)
    rr_wide = jnp.dot(r_wide, r_wide)
    dv = jnp.where(valid, (b_wide / rr_wide) * r_wide, 0.0)
    dtype = state.velocity.dtype
    velocity = state.velocity.at[k].set((v_k + dv).astype(dtype)).at[p].set(
        (v_p - dv).astype(dtype))
    b, rr = b_wide.astype(dtype), rr_wide.astype(dtype)
    if row_horizon:
        speed_bound = jnp.maximum(speed_bound, jnp.maximum(jnp.max(jnp.abs(velocity[k])),
                                                           jnp.max(jnp.abs(velocity[p]))))

    # Free flights closed by this collision (only those that began at a collision).
    speed_k = jnp.linalg.norm(state.velocity[k])
    speed_p = jnp.linalg.norm(state.velocity[p])
    age_k, age_p = flight_age[k], flight_age[p]
    closed_k = valid & jnp.isfinite(age_k)
    closed_p = valid & jnp.isfinite(age_p)
    flight_length = (tally.flight_length + jnp.where(closed_k, speed_k * age_k, 0.0)
                     + jnp.where(closed_p, speed_p * age_p, 0.0))
    flights = tally.flights + closed_k.astype(jnp.int32) + closed_p.astype(jnp.int32)
    speed_bins = tally.speed_bins
    if speed_bins is not None:
        # Fig. 6: the time between collisions l/C of a disk against its speed C.
        speeds = jnp.stack([jnp.linalg.norm(state.velocity[k]), jnp.linalg.norm(state.velocity[p])])
        ages = jnp.stack([age_k, age_p])
        closed = jnp.stack([closed_k, closed_p])
        n_bins = speed_bins.flights.shape[0]
        index = jnp.clip(jnp.floor(speeds / state.speed_bin_width), 0, n_bins - 1).astype(jnp.int32)
        safe_age = jnp.where(closed, ages, 0.0)
        speed_bins = SpeedBins(
            flights=speed_bins.flights.at[index].add(closed.astype(jnp.int32)),
            time=speed_bins.time.at[index].add(safe_age),
            length=speed_bins.length.at[index].add(safe_age * speeds))
    flight_age = jnp.where(valid, flight_age.at[k].set(0.0).at[p].set(0.0), flight_age)
    collision_count = state.collision_count.at[k].add(valid).at[p].add(valid)

    # Re-predict the two disks whose trajectories (may have) changed.  Nobody
    # else's entry changes (see the invariant in the module docstring).
    event_partner, event_stamp = state.event_partner, state.event_stamp
    row_min = jnp.asarray(jnp.inf, position.dtype)
    for disk in (k, p):
        time, partner, collision = _own_entry(position, velocity, disk, L, tol_sq,
                                              speed_bound)
        event_time = event_time.at[disk].set(time)
        event_partner = event_partner.at[disk].set(partner)
        event_stamp = event_stamp.at[disk].set(jnp.where(collision, collision_count[partner], -1))
        row_min = jnp.minimum(row_min, time)
    overlap = row_min < 0

    status = state.status
    status = jnp.where((status == Status.OK) & overlap, Status.OVERLAP, status)
    finite = jnp.isfinite(dt) & jnp.all(jnp.isfinite(dv))
    status = jnp.where((status == Status.OK) & ~finite & ~jnp.isposinf(dt),
                       Status.NON_FINITE, status)
    status = jnp.where((status == Status.OK) & jnp.isposinf(dt), Status.NO_EVENT, status)
    # A replica that went bad must not move on (its numbers are excluded anyway).
    ok = status == Status.OK
    state = EngineState(
        position=jnp.where(ok, position, state.position),
        velocity=jnp.where(ok, velocity, state.velocity),
        box_length=L,
        overlap_tol_sq=tol_sq,
        event_time=event_time,
        event_partner=event_partner,
        event_stamp=event_stamp,
        collision_count=collision_count,
        flight_age=flight_age,
        status=status.astype(jnp.int32),
        thermal=thermal,
        diffusion=diffusion,
        speed_bin_width=state.speed_bin_width,
    )
    pair = jnp.stack([jnp.minimum(k, p), jnp.maximum(k, p)]).astype(jnp.int32)
    tally = ChunkTally(
        elapsed=tally.elapsed + jnp.where(ok, dt, 0.0),
        collisions=tally.collisions + valid.astype(jnp.int32),
        events=tally.events + 1,
        flight_length=flight_length,
        flights=flights,
        virial=tally.virial + jnp.where(valid, jnp.abs(b), 0.0),
        min_separation_sq=jnp.minimum(tally.min_separation_sq, jnp.minimum(
            jnp.where(valid, rr, jnp.inf), jnp.where(overlap, row_min + 2.0, jnp.inf))),
        last_pair=jnp.where(valid, pair, tally.last_pair),
        thermal=thermal_tally,
        diffusion=tally.diffusion,
        speed_bins=speed_bins,
    )
    return state, tally, speed_bound


def run_chunk(scene: Scene):
    """``chunk(state, n_collisions, max_events) -> (state, tally)`` for one replica.

    Only what changes the compiled code is captured: whether the scene has
    slices, the number of speed bins and of diffusion lags, and the horizon
    kind (thermal channels and diffusion are also seen in the state's pytree:
    a scene without them carries ``None`` and compiles none of that code).
    Shapes and dtype come from the state, the box length, overlap tolerance,
    thermal rates and sample interval travel in the state, ``n_collisions`` / ``max_events`` are
    traced, so scenes that differ only in numbers share one compilation.  A
    replica stops early with a non-OK status; one that spends ``max_events``
    events without reaching ``n_collisions`` gets ``Status.EVENT_BUDGET``.
    At the end of a chunk every disk's thermal flight is closed, so chunks
    tile the run exactly.

    ``jax.vmap`` of the returned function runs :func:`run_chunk_batched`
    (``custom_vmap``) when the state has no thermal, diffusion or speed-bin
    parts, and the plain ``vmap`` of this loop otherwise.
    """
    return _functions_for(*_static_key(scene))[0]


def run_chunk_batched(scene: Scene):
    """``batched(state, n_collisions, max_events) -> (state, tally)`` for a batched
    state (leading replica axis R on every leaf, as ``initial_ensemble`` builds).

    Same semantics as ``jax.vmap(run_chunk(scene), in_axes=(0, None, None))``
    (which dispatches here); ``n_collisions`` / ``max_events`` may also be (R,)
    per-replica limits.  Dynamics-only states run the (N, R)-layout loop, others
    the vmapped single-replica loop.
    """
    return _functions_for(*_static_key(scene))[2]


def run_sampled(scene: Scene):
    """``sampled(state, n_samples, max_events_per_sample) -> (state, tally)``.

    Advances the replica by ``n_samples`` sample intervals of simulated time
    (``state.diffusion.interval``), each ending exactly on the sample time,
    where the diffusion correlator takes its sample.  Needs a diffusion scene.
    """
    if not scene.diffusion:
        raise ValueError("run_sampled needs a scene with diffusion=True")
    return _functions_for(*_static_key(scene))[1]


def _flag_non_finite(state: EngineState) -> EngineState:
    """End of a chunk: a replica with a non-finite position or velocity is flagged
    NON_FINITE.  A NaN velocity component does not always reach an event time (the
    per-pair horizon treats it like a zero component), so without this check such
    a replica could finish "ok" with NaN in its tallies."""
    finite = jnp.all(jnp.isfinite(state.position)) & jnp.all(jnp.isfinite(state.velocity))
    status = jnp.where((state.status == Status.OK) & ~finite, Status.NON_FINITE, state.status)
    return state._replace(status=status.astype(jnp.int32))


def _static_key(scene: Scene):
    return (scene.slices > 0, scene.speed_bins,
            scene.diffusion_lags if scene.diffusion else 0, scene.row_horizons)


def compiler_options() -> dict:
    """XLA options for compiling batched chunks: ``jax.jit(..., compiler_options=...)``.

    On CPU, 512-bit vectors where the CPU has them (XLA:CPU's default is 256):
    the row loop is the bulk of the work and runs 16 % faster (N = 64, nu = 0.6,
    one core).  Results do not change (same IEEE operations, wider registers).
    """
    return {"xla_cpu_prefer_vector_width": 512} if jax.default_backend() == "cpu" else {}


_INT32_MAX = np.iinfo(np.int32).max


@functools.lru_cache(maxsize=None)
def _functions_for(slices: bool, speed_bins: int, lags: int, row_horizon: bool = False):
    def advance(state, tally, collision_limit, event_limit, duration):
        """Events until a limit or until the next event lies beyond ``duration``
        from the start of this call; then drift to exactly ``duration`` if finite."""
        start = tally.elapsed

        def cond(carry):
            st, ta = carry
            remaining = duration - (ta.elapsed - start)
            # ~(t > remaining), not t <= remaining: a NaN event time must be popped
            # (and flagged NON_FINITE by _event), not taken for "nothing to do".
            return ((st.status == Status.OK) & (ta.collisions < collision_limit)
                    & (ta.events < event_limit) & ~(jnp.min(st.event_time) > remaining))

        def cond3(carry):
            return cond(carry[:2])

        def body(carry):
            return _event(row_horizon, *carry)

        # Row horizons need a bound on every disk's speed: exact at the start of
        # each call, then raised by each collision's new velocities (a bound, not
        # the running max, so the batched loop can keep the same numbers cheaply).
        bound = jnp.max(jnp.abs(state.velocity)) if row_horizon else None
        state, tally, _ = jax.lax.while_loop(cond3, body, (state, tally, bound))
        remaining = duration - (tally.elapsed - start)
        reached = jnp.min(state.event_time) > remaining
        rest = jnp.where((state.status == Status.OK) & reached & jnp.isfinite(remaining),
                         remaining, 0.0)
        state, tally = _drift(state, tally, rest)
        return state, tally, reached

    def close(state, tally):
        if state.thermal is not None:
            th = state.thermal
            deviation, thermal_tally = _thermal.close_flights(
                th, tally.thermal, th.deviation, th.age, state.velocity[:, 1],
                state.position[:, 1], 1.0 / state.box_length)
            state = state._replace(thermal=th._replace(
                deviation=deviation, age=jnp.zeros_like(th.age)))
            tally = tally._replace(thermal=thermal_tally)
        return _flag_non_finite(state), tally

    def flag_budget(state, short):
        status = jnp.where((state.status == Status.OK) & short, Status.EVENT_BUDGET, state.status)
        return state._replace(status=status.astype(jnp.int32))

    def chunk(state: EngineState, n_collisions, max_events):
        tally = _empty_tally(state, slices, speed_bins, lags)
        state, tally, _ = advance(state, tally, n_collisions, max_events,
                                  jnp.asarray(jnp.inf, state.position.dtype))
        state = flag_budget(state, tally.collisions < n_collisions)
        return close(state, tally)

    def sampled(state: EngineState, n_samples, max_events_per_sample):
        def one_sample(_, carry):
            st, ta = carry
            st, ta, reached = advance(st, ta, _INT32_MAX, ta.events + max_events_per_sample,
                                      st.diffusion.interval)
            st = flag_budget(st, ~reached)
            unwrapped = st.position + st.box_length * st.diffusion.image
            diffusion, dtally = _diffusion.record_sample(st.diffusion, ta.diffusion, unwrapped,
                                                         st.velocity)
            ok = st.status == Status.OK
            keep = lambda new, old: jax.tree_util.tree_map(
                lambda a, b: jnp.where(ok, a, b), new, old)
            return st._replace(diffusion=keep(diffusion, st.diffusion)), \
                ta._replace(diffusion=keep(dtally, ta.diffusion))

        tally = _empty_tally(state, slices, speed_bins, lags)
        state, tally = jax.lax.fori_loop(0, n_samples, one_sample, (state, tally))
        return close(state, tally)

    cfg = (slices, speed_bins, lags, row_horizon)

    def chunk_batched(state: EngineState, n_collisions, max_events):
        return _chunk_tiles(cfg, state, n_collisions, max_events)

    def broadcast(state, state_batched, axis_size):
        return jax.tree_util.tree_map(
            lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x)),
            state, state_batched)

    vmappable = jax.custom_batching.custom_vmap(chunk)

    @vmappable.def_vmap
    def _chunk_vmap_rule(axis_size, in_batched, state, n_collisions, max_events):
        out = _chunk_tiles(cfg, broadcast(state, in_batched[0], axis_size), n_collisions,
                           max_events)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    sampled_vmappable = jax.custom_batching.custom_vmap(sampled)

    @sampled_vmappable.def_vmap
    def _sampled_vmap_rule(axis_size, in_batched, state, n_samples, max_events_per_sample):
        if in_batched[1]:
            raise ValueError("the number of samples must be the same for every replica")
        out = _chunk_tiles(cfg, broadcast(state, in_batched[0], axis_size), _INT32_MAX,
                           max_events_per_sample, n_samples)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return vmappable, sampled_vmappable, chunk_batched, chunk, sampled


def _plain_chunk(scene: Scene):
    """The single-replica chunk without the ``custom_vmap`` dispatch: ``jax.vmap``
    of it is the reference the batched path is tested against."""
    return _functions_for(*_static_key(scene))[3]


def _plain_sampled(scene: Scene):
    """The single-replica sampled chunk without the ``custom_vmap`` dispatch
    (the reference for the batched sampled loop)."""
    return _functions_for(*_static_key(scene))[4]


# ---------------------------------------------------------------------------
# Batched fast path: R replicas on (field, N, R) arrays (module docstring)
# ---------------------------------------------------------------------------

#: Events between two clock resets of the batched loop (positions advanced and wrapped).
_REBASE_EVERY = 16
#: The same inside a sample interval of a diffusion scene (t_c/8 by default: about
#: N/16 collisions per replica), where a tile waits for its slowest replica before
#: the sample: blocks of 4 waste fewer idle events than 16 (N = 64, nu = 0.3,
#: 64 replicas, one core: 0.78 s against 0.90 s with 4 origins; 2 is no better).
_SAMPLED_BLOCK = 4
#: N x R elements per array of one tile of replicas (128 KiB in float64; measured
#: best or level at N = 64 .. 1024 on a 2 MiB-L2 core).
_TILE_ELEMENTS = 16384

# Rows of the per-disk float array F (5, N, R); positions are x0 = x(t) - v t.
_X, _Y, _VX, _VY, _FLIGHT_START = range(5)
# Rows of the per-disk int array I (3, N, R).
_PARTNER, _STAMP, _COUNT = range(3)
# Rows of the per-replica tallies: floats TF (5, R) and ints TI (6, R).
_CLOCK, _ELAPSED, _FLIGHT_LENGTH, _VIRIAL, _MIN_SQ = range(5)
_STATUS, _COLLISIONS, _EVENTS, _FLIGHTS, _PAIR_I, _PAIR_J = range(6)

_PROMISE = jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS
_DROP = jax.lax.GatherScatterMode.FILL_OR_DROP
# scatter of (C, 2, R) updates at (disk, replica) index pairs of shape (2, R, 2)
_SCATTER_FIELDS = jax.lax.ScatterDimensionNumbers(
    update_window_dims=(0,), inserted_window_dims=(1, 2), scatter_dims_to_operand_dims=(1, 2))
_GATHER_FIELDS = jax.lax.GatherDimensionNumbers(
    offset_dims=(0,), collapsed_slice_dims=(1, 2), start_index_map=(1, 2))
_SCATTER_ONE = jax.lax.ScatterDimensionNumbers(
    update_window_dims=(), inserted_window_dims=(0, 1), scatter_dims_to_operand_dims=(0, 1))


def _per_replica(state, n_collisions, max_events):
    r = state.event_time.shape[0]
    return (jnp.broadcast_to(jnp.asarray(n_collisions, jnp.int32), (r,)),
            jnp.broadcast_to(jnp.asarray(max_events, jnp.int32), (r,)))


def _tile_shape(replicas: int, n_disks: int):
    """(tiles, replicas per tile): tiles of about _TILE_ELEMENTS / N replicas."""
    target = max(16, _TILE_ELEMENTS // n_disks)
    tiles = max(1, -(-replicas // target))
    return tiles, -(-replicas // tiles)


def _chunk_tiles(cfg, state: EngineState, n_collisions, max_events, n_samples=None):
    """The batched chunk: split R replicas into tiles (padded with PADDING
    replicas that never move), run the tiles one after the other.  ``cfg`` is
    ``(slices, speed_bins, lags, row_horizon)``; with ``n_samples`` it is the sampled
    chunk (``max_events`` then counts per sample interval)."""
    n_collisions, max_events = _per_replica(state, n_collisions, max_events)
    replicas, n_disks = state.event_time.shape
    tiles, size = _tile_shape(replicas, n_disks)
    if tiles == 1:
        return _chunk_nr(cfg, state, n_collisions, max_events, n_samples)
    pad = tiles * size - replicas
    args = (state, n_collisions, max_events)
    if pad:
        state, n_collisions, max_events = jax.tree_util.tree_map(
            lambda x: jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]), args)
        state = state._replace(status=state.status.at[replicas:].set(Status.PADDING))
        args = (state, n_collisions, max_events)
    args = jax.tree_util.tree_map(lambda x: x.reshape((tiles, size) + x.shape[1:]), args)
    out = jax.lax.map(lambda a: _chunk_nr(cfg, *a, n_samples), args)
    return jax.tree_util.tree_map(lambda x: x.reshape((tiles * size,) + x.shape[2:])[:replicas],
                                  out)


def _indices(disks):
    """(disk, replica) index pairs (M, R, 2) for :func:`_gather` / ``lax.scatter``."""
    cols = jax.lax.broadcasted_iota(jnp.int32, disks.shape, disks.ndim - 1)
    return jnp.stack([disks, cols], axis=-1)


def _gather(a, at):
    """a (C, N, R) at index pairs ``at`` (M, R, 2) -> (C, M, R)."""
    return jax.lax.gather(a, at, _GATHER_FIELDS, (a.shape[0], 1, 1), mode=_PROMISE)


def _argmin_rows(a, axis):
    """(min, first index of the min) along ``axis``: a min and an index-min
    reduction (jnp.argmin's variadic reduction is ~7x slower on XLA:CPU)."""
    m = jnp.min(a, axis=axis, keepdims=True)
    iota = jax.lax.broadcasted_iota(a.dtype, a.shape, axis)
    index = jnp.min(jnp.where(a == m, iota, a.shape[axis]), axis=axis)
    index = jnp.minimum(index, a.shape[axis] - 1)           # all NaN: stay in bounds
    return jnp.squeeze(m, axis), index.astype(jnp.int32)


def _chunk_nr(cfg, state: EngineState, n_collisions, max_events, n_samples=None):
    """The batched chunk of one tile; see the module docstring for the layout.

    Without ``n_samples``: events until each replica has ``n_collisions``
    collisions (or ``max_events`` events).  With it (diffusion scenes): that
    many sample intervals of each replica's own simulated time; inside one
    interval a replica takes the events that precede its sample time (at most
    ``max_events`` of them) and then idles until every replica of the tile has
    reached its sample time, when all are advanced to it exactly and the
    correlator (:func:`jaxdem.diffusion.record_sample_batched`) takes the sample.
    """
    slices, n_bins, lags, row_horizon = cfg
    sampled = n_samples is not None
    replicas, n = state.event_time.shape
    dtype = state.position.dtype
    L = state.box_length.astype(dtype)
    inv_L = 1.0 / L
    wrap = lambda x: x - L * jnp.floor(x * inv_L)

    F = jnp.stack([state.position[:, :, 0].T, state.position[:, :, 1].T,
                   state.velocity[:, :, 0].T, state.velocity[:, :, 1].T, -state.flight_age.T])
    ET = state.event_time.T
    I = jnp.stack([state.event_partner.T, state.event_stamp.T, state.collision_count.T])
    zero = jnp.zeros((replicas,), dtype)
    TF = jnp.stack([zero, zero, zero, zero, jnp.full((replicas,), jnp.inf, dtype)])
    izero = jnp.zeros((replicas,), jnp.int32)
    TI = jnp.stack([state.status, izero, izero, izero, izero - 1, izero - 1])
    # Thermal channels (passive): deviation (C, N, R), flight start time (1, N, R),
    # and a ThermalState of per-replica constants in the shapes jaxdem.thermal
    # broadcasts: rate (R, C), slice spacing (R,), gamma = 1/L as (R, 1).
    th = state.thermal
    thermal = ()
    if th is not None:
        consts = th._replace(deviation=None, age=None)
        gamma = inv_L[:, None]
        channels = jnp.zeros(th.rate.shape, dtype)
        thermal = (jnp.transpose(th.deviation, (2, 1, 0)), -th.age.T[None],
                   ThermalTally(flux=channels, slices=channels if slices else None))

    # Optional parts of the loop carry (only what the scene has is traced):
    # periodic images (2, N, R) for unwrapped positions, speed-bin sums (1, B, R)
    # int and (2, B, R) float, and in sampled chunks the per-replica event limit
    # and sample time (relative to the clock reset) of the current interval.
    extra = {"limit": max_events}
    dstate = dtally = None
    if state.diffusion is not None:
        dstate, dtally = _diffusion.to_batched_layout(
            state.diffusion, jax.vmap(lambda _: _diffusion.empty_tally(lags, dtype))(zero))
        extra["image"] = dstate.image
    if n_bins:
        width = state.speed_bin_width.astype(dtype)[None]                 # (1, R)
        extra["bins_i"] = jnp.zeros((1, n_bins, replicas), jnp.int32)
        extra["bins_f"] = jnp.zeros((2, n_bins, replicas), dtype)
    if sampled:
        extra["deadline"] = jnp.zeros((replicas,), dtype)
    if row_horizon:
        # bound on |v_j|_inf for the row horizons, as in the single-replica loop
        extra["vbound"] = jnp.max(jnp.abs(state.velocity), axis=(1, 2)).astype(dtype)

    def active_of(TI, extra):
        return ((TI[_STATUS] == Status.OK) & (TI[_COLLISIONS] < n_collisions)
                & (TI[_EVENTS] < extra["limit"]))

    def event(_, carry):
        F, ET, I, TF, TI, thermal, extra = carry
        t, k = _argmin_rows(ET, 0)
        active = active_of(TI, extra)
        if sampled:
            active = active & ~(t > extra["deadline"])           # NaN: pop it and flag it
        gk = _gather(I, _indices(k[None]))[:, 0]                 # (3, R) at k
        p, stamp = gk[_PARTNER], gk[_STAMP]
        ids = jnp.stack([k, p])                                   # (2, R)
        at = _indices(ids)                                        # (2, R, 2)
        old = _gather(F, at)                                      # (5, 2, R)
        old_i = _gather(I, at)                                    # (3, 2, R)
        cnt_old = old_i[_COUNT]
        valid = active & (stamp >= 0) & (stamp == cnt_old[1])
        clock_old = TF[_CLOCK]
        clock = jnp.where(active, t, clock_old)

        if thermal:
            # Close the two disks' thermal flights, from the state already gathered
            # (a second gather of F made XLA copy F twice per event: +40 us at
            # N = 64, R = 256).  If p == k (a row with no event at all) the second
            # flight is closed over zero time, which adds nothing and changes
            # nothing, and both writes to k carry k's values.  (The single-replica
            # loop closes another disk's flight then: exact as well, since a flight
            # may be closed at any time; the two differ only in round-off.)
            TD, TS, ttally = thermal
            same = p == k
            ty = wrap(old[_Y] + old[_VY] * clock)
            tstart = _gather(TS, at)[0]
            tau = jnp.where(active, clock - tstart, 0.0)
            tau = jnp.stack([tau[0], jnp.where(same, 0.0, tau[1])])
            phi0 = jnp.transpose(_gather(TD, at), (1, 2, 0))      # (2, R, C)
            phi, ttally = _thermal.close_flights(consts, ttally, phi0, tau, old[_VY], ty, gamma)
            phi = jnp.stack([phi[0], jnp.where(same[:, None], phi[0], phi[1])])
            TD = jax.lax.scatter(TD, at, jnp.transpose(phi, (2, 0, 1)), _SCATTER_FIELDS,
                                 mode=_PROMISE)
            TS = jax.lax.scatter(TS, at, jnp.where(active, clock, tstart)[None],
                                 _SCATTER_FIELDS, mode=_PROMISE)
            thermal = (TD, TS, ttally)

        # Elastic collision (as in the single-replica loop).
        dvx, dvy = old[_VX, 1] - old[_VX, 0], old[_VY, 1] - old[_VY, 0]    # for r only
        rx = (old[_X, 1] - old[_X, 0]) + dvx * clock
        ry = (old[_Y, 1] - old[_Y, 0]) + dvy * clock
        rx = rx - L * jnp.round(rx * inv_L)
        ry = ry - L * jnp.round(ry * inv_L)
        # The velocity update in float64 whatever the dtype (see the single-replica loop).
        wide = jnp.float64
        vx_w, vy_w = old[_VX].astype(wide), old[_VY].astype(wide)
        rx_w, ry_w = rx.astype(wide), ry.astype(wide)
        b_w = rx_w * (vx_w[1] - vx_w[0]) + ry_w * (vy_w[1] - vy_w[0])
        rr_w = rx_w * rx_w + ry_w * ry_w
        f = jnp.where(valid, b_w / rr_w, 0.0)
        ux_w, uy_w = f * rx_w, f * ry_w
        sign = jnp.array([-1.0, 1.0], wide)[:, None]              # k gains, p loses
        ux, uy = ux_w.astype(dtype), uy_w.astype(dtype)
        b, rr = b_w.astype(dtype), rr_w.astype(dtype)
        shift_x = jnp.where(valid, ux * clock, 0.0)               # (not 0 * inf at rest)
        shift_y = jnp.where(valid, uy * clock, 0.0)
        sign_d = sign.astype(dtype)
        new = jnp.stack([old[_X] + sign_d * shift_x, old[_Y] + sign_d * shift_y,
                         (vx_w - sign * ux_w).astype(dtype), (vy_w - sign * uy_w).astype(dtype),
                         jnp.where(valid, clock, old[_FLIGHT_START])])
        # Materialized: otherwise XLA fuses this per-replica arithmetic into the row
        # loop and repeats it for every particle slot (measured 4x slower rows).
        new, clock = jax.lax.optimization_barrier((new, clock))
        vi = valid.astype(jnp.int32)
        cnt_new = cnt_old + vi
        age = clock - old[_FLIGHT_START]
        closed = valid & jnp.isfinite(age)                        # (2, R)
        speed = jnp.sqrt(old[_VX] ** 2 + old[_VY] ** 2)
        lengths = jnp.where(closed, speed * age, 0.0)
        F = jax.lax.scatter(F, at, new, _SCATTER_FIELDS, mode=_PROMISE)
        if n_bins:
            # Fig. 6: flight time l/C against the speed C, as in the single-replica loop
            # (NaN speeds, in replicas flagged at this event, land in the last bin).
            scaled = speed / width
            index = jnp.maximum(jnp.where(scaled < n_bins, jnp.floor(scaled), n_bins - 1), 0)
            bat = _indices(index.astype(jnp.int32))
            safe_age = jnp.where(closed, age, 0.0)
            extra = dict(extra, bins_i=jax.lax.scatter_add(
                extra["bins_i"], bat, closed.astype(jnp.int32)[None], _SCATTER_FIELDS,
                mode=_DROP), bins_f=jax.lax.scatter_add(
                extra["bins_f"], bat, jnp.stack([safe_age, safe_age * speed]), _SCATTER_FIELDS,
                mode=_DROP))

        if row_horizon:
            speed_k = jnp.maximum(jnp.abs(new[_VX]), jnp.abs(new[_VY]))       # (2, R)
            extra = dict(extra, vbound=jnp.maximum(extra["vbound"],
                                                   jnp.maximum(speed_k[0], speed_k[1])))
        # The two rows (2, N, R) against the updated arrays (k's row holds (k, p)).
        row_dvx = F[_VX][None] - new[_VX][:, None]
        row_dvy = F[_VY][None] - new[_VY][:, None]
        c = clock[None, None]
        row = _row_contacts if row_horizon else _row_times
        s = row((F[_X][None] - new[_X][:, None]) + row_dvx * c,
                (F[_Y][None] - new[_Y][:, None]) + row_dvy * c,
                row_dvx, row_dvy, L[None, None], inv_L[None, None],
                state.overlap_tol_sq.astype(dtype)[None, None])
        s = jax.lax.optimization_barrier(s)                      # one loop, materialized
        smin, m = _argmin_rows(s, 1)                              # (2, R)
        if row_horizon:
            smin, collision = _entry_with_row_horizon(
                smin, _row_horizon(L[None], speed_k, extra["vbound"][None]))
        else:
            collision = _is_collision(smin)
        cnt_at = jnp.where(m == k[None], cnt_new[0][None],
                           jnp.where(m == p[None], cnt_new[1][None],
                                     _gather(I, _indices(m))[_COUNT]))

        row_min = jnp.minimum(smin[0], smin[1])
        overlap = row_min < 0
        finite = jnp.isfinite(t) & jnp.isfinite(ux) & jnp.isfinite(uy)
        status = TI[_STATUS]
        ok0 = active & (status == Status.OK)
        status = jnp.where(ok0 & overlap, Status.OVERLAP, status)
        status = jnp.where(ok0 & ~overlap & ~finite & ~jnp.isposinf(t), Status.NON_FINITE,
                           status)
        status = jnp.where((status == Status.OK) & active & jnp.isposinf(t), Status.NO_EVENT,
                           status)
        ok = active & (status == Status.OK)
        # New entries of k and p; an idle replica keeps its own.  (A replica flagged
        # at this event keeps the event's velocity update in F, where the
        # single-replica loop keeps the old velocities; flagged replicas are
        # excluded from every result and never move again.)
        own_t = jnp.where(active[None], smin + clock[None], _gather(ET[None], at)[0])
        own_i = jnp.where(active[None, None],
                          jnp.stack([m, jnp.where(collision, cnt_at, -1), cnt_new]), old_i)
        ET = jax.lax.scatter(ET, at, own_t, _SCATTER_ONE, mode=_PROMISE)
        I = jax.lax.scatter(I, at, own_i, _SCATTER_FIELDS, mode=_PROMISE)

        TF = jnp.stack([
            jnp.where(ok, clock, clock_old),
            TF[_ELAPSED] + jnp.where(ok, t - clock_old, 0.0),
            TF[_FLIGHT_LENGTH] + lengths[0] + lengths[1],
            TF[_VIRIAL] + jnp.where(valid, jnp.abs(b), 0.0),
            jnp.minimum(TF[_MIN_SQ], jnp.minimum(jnp.where(valid, rr, jnp.inf),
                                                 jnp.where(overlap & active, row_min + 2.0,
                                                           jnp.inf)))])
        TI = jnp.stack([
            status.astype(jnp.int32), TI[_COLLISIONS] + vi,
            TI[_EVENTS] + active.astype(jnp.int32),
            TI[_FLIGHTS] + closed[0].astype(jnp.int32) + closed[1].astype(jnp.int32),
            jnp.where(valid, jnp.minimum(k, p), TI[_PAIR_I]),
            jnp.where(valid, jnp.maximum(k, p), TI[_PAIR_J])])
        return F, ET, I, TF, TI, thermal, extra

    def rebase(carry):
        """Clock reset: every position advanced to the clock and wrapped."""
        F, ET, I, TF, TI, thermal, extra = carry
        clock = TF[_CLOCK][None]
        x, y = F[_X] + F[_VX] * clock, F[_Y] + F[_VY] * clock
        if "image" in extra:
            # the images crossed, for unwrapped positions (x + L image is continuous)
            sx, sy = jnp.floor(x * inv_L), jnp.floor(y * inv_L)
            x, y = x - L * sx, y - L * sy
            extra = dict(extra, image=extra["image"] + jnp.stack([sx, sy]).astype(jnp.int32))
        else:
            x, y = wrap(x), wrap(y)
        F = jnp.stack([x, y, F[_VX], F[_VY], F[_FLIGHT_START] - clock])
        if thermal:
            thermal = (thermal[0], thermal[1] - clock[None], thermal[2])
        if sampled:
            extra = dict(extra, deadline=extra["deadline"] - clock[0])
        return F, ET - clock, I, TF.at[_CLOCK].set(0.0), TI, thermal, extra

    block = _SAMPLED_BLOCK if sampled else _REBASE_EVERY

    def body(carry):
        return rebase(jax.lax.fori_loop(0, block, event, carry))

    def pending(carry):
        active = active_of(carry[4], carry[6])
        if sampled:
            active = active & ~(jnp.min(carry[1], axis=0) > carry[6]["deadline"])
        return jnp.any(active)

    carry = (F, ET, I, TF, TI, thermal, extra)
    if not sampled:
        carry = jax.lax.while_loop(pending, body, carry)
    else:
        def one_sample(_, c):
            carry, dstate, dtally = c
            F, ET, I, TF, TI, thermal, extra = carry
            extra = dict(extra, limit=TI[_EVENTS] + max_events, deadline=dstate.interval)
            if row_horizon:
                extra["vbound"] = jnp.max(jnp.maximum(jnp.abs(F[_VX]), jnp.abs(F[_VY])), axis=0)
            carry = jax.lax.while_loop(pending, body, (F, ET, I, TF, TI, thermal, extra))
            F, ET, I, TF, TI, thermal, extra = carry
            # Every replica of the tile is past its events before its sample time
            # (or flagged, or out of events: EVENT_BUDGET); advance the good ones to it.
            status = TI[_STATUS]
            ok = status == Status.OK
            reached = jnp.min(ET, axis=0) > extra["deadline"]
            status = jnp.where(ok & ~reached, Status.EVENT_BUDGET, status)
            ok = ok & reached
            clock_old = TF[_CLOCK]
            TF = TF.at[_CLOCK].set(jnp.where(ok, extra["deadline"], clock_old))
            TF = TF.at[_ELAPSED].add(jnp.where(ok, extra["deadline"] - clock_old, 0.0))
            carry = rebase((F, ET, I, TF, TI.at[_STATUS].set(status), thermal, extra))
            F, image = carry[0], carry[6]["image"]
            unwrapped = jnp.stack([F[_X] + L * image[0], F[_Y] + L * image[1]])
            dstate, dtally = _diffusion.record_sample_batched(
                dstate, dtally, unwrapped, jnp.stack([F[_VX], F[_VY]]), ok)
            return carry, dstate, dtally

        carry, dstate, dtally = jax.lax.fori_loop(0, n_samples, one_sample,
                                                  (carry, dstate, dtally))
    F, ET, I, TF, TI, thermal, extra = carry
    status = TI[_STATUS]
    if not sampled:
        status = jnp.where((status == Status.OK) & (TI[_COLLISIONS] < n_collisions),
                           Status.EVENT_BUDGET, status)
    finite = jnp.all(jnp.isfinite(F[:_FLIGHT_START]), axis=(0, 1))   # as _flag_non_finite
    status = jnp.where((status == Status.OK) & ~finite, Status.NON_FINITE,
                       status).astype(jnp.int32)
    thermal_state = thermal_tally = None
    if thermal:
        # End of chunk: close every disk's thermal flight (the clock is 0 here).
        TD, TS, ttally = thermal
        phi, thermal_tally = _thermal.close_flights(
            consts, ttally, jnp.transpose(TD, (1, 2, 0)), -TS[0], F[_VY], F[_Y], gamma)
        thermal_state = th._replace(deviation=jnp.transpose(phi, (1, 0, 2)),
                                    age=jnp.zeros_like(th.age))
    diffusion_state = diffusion_tally = speed_bins = None
    if dstate is not None:
        diffusion_state, diffusion_tally = _diffusion.from_batched_layout(
            dstate._replace(image=extra["image"]), dtally)
    if n_bins:
        speed_bins = SpeedBins(flights=extra["bins_i"][0].T, time=extra["bins_f"][0].T,
                               length=extra["bins_f"][1].T)
    out = state._replace(
        diffusion=diffusion_state,
        position=jnp.stack([F[_X].T, F[_Y].T], axis=-1),
        velocity=jnp.stack([F[_VX].T, F[_VY].T], axis=-1),
        event_time=ET.T, event_partner=I[_PARTNER].T, event_stamp=I[_STAMP].T,
        collision_count=I[_COUNT].T, flight_age=-F[_FLIGHT_START].T, status=status,
        thermal=thermal_state)
    tally = ChunkTally(
        elapsed=TF[_ELAPSED], collisions=TI[_COLLISIONS], events=TI[_EVENTS],
        flight_length=TF[_FLIGHT_LENGTH], flights=TI[_FLIGHTS], virial=TF[_VIRIAL],
        min_separation_sq=TF[_MIN_SQ], last_pair=jnp.stack([TI[_PAIR_I], TI[_PAIR_J]], axis=-1),
        thermal=thermal_tally, diffusion=diffusion_tally, speed_bins=speed_bins)
    return out, tally

