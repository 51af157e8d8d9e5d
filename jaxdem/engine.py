"""Event-driven hard-disk dynamics for ONE replica: ``init_state`` / ``run_chunk``.

Contract
--------
* ``init_state(scene, positions, velocities)`` builds an :class:`EngineState`
  (a pytree of fixed-shape arrays, O(N) memory) with every disk's next event
  predicted.  ``run_chunk(scene)`` returns a pure function
  ``chunk(state, n_collisions, max_events) -> (state, ChunkTally)`` that
  advances the replica until it has performed ``n_collisions`` collisions (or
  flagged itself), inside one ``lax.while_loop``.  Batching over replicas is the
  caller's: ``jax.jit(jax.vmap(chunk, in_axes=(0, None, None)))``.
* Exactness: collisions happen in time order and none is missed on any box with
  L > 2 d (the scene enforces it), including dilute boxes where flights exceed
  L/2 (periodic images are handled by *horizon* events, see below).
* Round-off: event times are stored relative to the replica's current time (all
  are shifted by the event interval at every event), so no absolute clock ever
  grows; pairs found overlapping and approaching collide at once, overlapping
  and receding ones are left to separate -- neither tunnels nor sticks.
* Per event the work is O(N): one argmin over the event array, two "rows" of N
  pair predictions (the two disks whose trajectories changed), a min-update of
  everybody else's prediction, and moving all disks (the dense form is the
  cheapest under ``vmap``).  No N x N array is carried.  Per-disk reads and
  writes are plain gathers/scatters on the popped indices: a dense one-hot
  (masked-sum) variant was measured slower on the 2-core CPU (1.17e5 vs
  1.45e5 collisions/s, N = 64, nu = 0.6, 64 replicas, float64).

Algorithm
---------
Each disk k holds one prediction: ``event_time[k]`` (time from now),
``event_partner[k]`` and ``event_stamp[k]`` (the partner's collision count when
predicted, or -1 for a horizon event).  The smallest entry is popped:

* if its stamp equals the partner's current collision count the pair's
  trajectories are the ones it was predicted from, and it is a real collision;
* otherwise it is stale (the partner collided meanwhile) or a horizon.

Either way the rows of the popped disk and of its partner are recomputed at
the current time; a real collision first updates the two velocities.  The
invariant "the true next collision (a, b) at t* is bounded by the entry of a or
b" holds because the last row recomputed among a, b contained (a, b), its
minimum went into that disk's entry, and entries are only lowered afterwards
(min-update with real collision candidates) or recomputed.  Valid entries are
real future collisions, so the popped valid entry is the true next collision.

Periodic images (horizons): a pair's row uses the minimum image r (|r_c| <= L/2).
Any other image must first close a gap of at least L - 1 - sign(v_c) r_c >= L/2 - 1
along some axis c, so it cannot touch before
tau_safe = min_c (L - 1 - sign(v_c) r_c) / |v_c|.  A minimum-image collision
predicted before tau_safe is exact; otherwise the pair contributes a horizon
event at tau_safe, where the row is recomputed with the then-nearest image.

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
    "run_sampled",
    "pair_prediction",
    "SpeedBins",
]


class Status:
    """Per-replica status codes (int32).  Anything but OK excludes the replica from averages."""

    OK = 0
    OVERLAP = 1        # a pair closer than 1 - tolerance
    NON_FINITE = 2     # NaN/inf in an event time or a velocity update
    NO_EVENT = 3       # nothing will ever happen (e.g. all disks at relative rest)
    EVENT_BUDGET = 4   # too many non-collision events for the collisions asked for

    NAMES = {0: "ok", 1: "overlap", 2: "non_finite", 3: "no_event", 4: "event_budget"}


class EngineState(NamedTuple):
    """Dynamic state of one replica (all times relative to the replica's present)."""

    position: jax.Array          # (N, 2) at the present time, in [0, L) after each chunk
    velocity: jax.Array          # (N, 2)
    box_length: jax.Array        # () traced, so changing nu does not recompile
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
    min_separation_sq: jax.Array  # () smallest squared pair distance seen at events
    last_pair: jax.Array         # (2,) int32 the last colliding pair (i < j), -1 if none
    thermal: ThermalTally | None = None
    diffusion: DiffusionTally | None = None
    speed_bins: SpeedBins | None = None


def _min_image(delta, box_length):
    return delta - box_length * jnp.round(delta / box_length)


def pair_prediction(delta, dvel, box_length):
    """Next event of pairs with displacements ``delta`` and relative velocities ``dvel``.

    Returns ``(tau, is_collision, dist_sq)``: time to the earliest contact of the
    minimum image if that precedes the horizon ``tau_safe`` (``is_collision``),
    otherwise ``tau_safe``; inf if neither ever happens.  Uses the root
    tau = (|r|^2 - 1) / (-b + sqrt(b^2 - |v|^2 (|r|^2 - 1))), b = r . v < 0, which
    has no cancellation for grazing pairs; overlapping approaching pairs get 0.
    """
    r = _min_image(delta, box_length)
    b = jnp.sum(r * dvel, axis=-1)
    dist_sq = jnp.sum(r * r, axis=-1)
    speed_sq = jnp.sum(dvel * dvel, axis=-1)
    excess = dist_sq - 1.0
    disc = b * b - speed_sq * excess
    hit = (b < 0) & (disc >= 0)
    root = excess / (-b + jnp.sqrt(jnp.where(hit, disc, 1.0)))
    tau_hit = jnp.where(hit, jnp.maximum(root, 0.0), jnp.inf)
    speed = jnp.abs(dvel)
    gap = box_length - 1.0 - jnp.sign(dvel) * r
    tau_axis = jnp.where(speed > 0, gap / jnp.where(speed > 0, speed, 1.0), jnp.inf)
    tau_safe = jnp.min(tau_axis, axis=-1)
    is_collision = tau_hit < tau_safe
    return jnp.where(is_collision, tau_hit, tau_safe), is_collision, dist_sq


def _row(position, velocity, k, box_length):
    """Predictions of disk k against every disk (self masked to inf)."""
    n = position.shape[0]
    tau, is_coll, dist_sq = pair_prediction(
        position - position[k], velocity - velocity[k], box_length)
    is_self = jnp.arange(n) == k
    tau = jnp.where(is_self, jnp.inf, tau)
    dist_sq = jnp.where(is_self, jnp.inf, dist_sq)
    return tau, is_coll & ~is_self, dist_sq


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
    return _predict_all(position, velocity, box_length)


@jax.jit
def _predict_all(position, velocity, box_length):
    n = position.shape[0]
    tau, is_coll, _ = jax.vmap(lambda k: _row(position, velocity, k, box_length))(jnp.arange(n))
    partner = jnp.argmin(tau, axis=1).astype(jnp.int32)
    rows = jnp.arange(n)
    stamp = jnp.where(is_coll[rows, partner], 0, -1).astype(jnp.int32)
    return EngineState(
        position=position,
        velocity=velocity,
        box_length=box_length,
        event_time=tau[rows, partner],
        event_partner=partner,
        event_stamp=stamp,
        collision_count=jnp.zeros(n, jnp.int32),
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


def _event(tolerance: float, state: EngineState, tally: ChunkTally):
    """Pop the earliest event, apply it if it is a real collision, re-predict."""
    tol_sq = (1.0 - tolerance) ** 2
    L = state.box_length
    k = jnp.argmin(state.event_time).astype(jnp.int32)
    dt = state.event_time[k]
    p = state.event_partner[k]
    valid = (state.event_stamp[k] >= 0) & (state.event_stamp[k] == state.collision_count[p])

    position, diffusion = _move(state, dt)
    event_time = state.event_time - dt
    flight_age = state.flight_age + dt

    # Thermal channels: close the two disks' flights (their velocities may change now).
    thermal, thermal_tally = state.thermal, tally.thermal
    if thermal is not None:
        pair_idx = jnp.stack([k, p])
        deviation, thermal_tally = _thermal.close_flights(
            thermal, thermal_tally, thermal.deviation[pair_idx], (thermal.age + dt)[pair_idx],
            state.velocity[pair_idx, 1], position[pair_idx, 1], 1.0 / L)
        thermal = thermal._replace(deviation=thermal.deviation.at[pair_idx].set(deviation),
                                   age=(thermal.age + dt).at[pair_idx].set(0.0))

    # Elastic collision along the line of centres of the image in contact; using
    # |r|^2 (not d^2) makes momentum and energy conservation exact for any r.
    r = _min_image(position[p] - position[k], L)
    dv_rel = state.velocity[p] - state.velocity[k]
    b = jnp.dot(r, dv_rel)
    dv = jnp.where(valid, (b / jnp.dot(r, r)) * r, 0.0)
    velocity = state.velocity.at[k].add(dv).at[p].add(-dv)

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

    # Re-predict the two disks whose trajectories (may have) changed.
    tau_k, coll_k, dsq_k = _row(position, velocity, k, L)
    tau_p, coll_p, dsq_p = _row(position, velocity, p, L)
    # Everyone else: lower their entry where k or p offers an earlier real collision.
    cand_k = jnp.where(coll_k, tau_k, jnp.inf)
    cand_p = jnp.where(coll_p, tau_p, jnp.inf)
    from_p = cand_p < cand_k
    cand = jnp.where(from_p, cand_p, cand_k)
    cand_partner = jnp.where(from_p, p, k)
    lower = cand < event_time
    event_time = jnp.where(lower, cand, event_time)
    event_partner = jnp.where(lower, cand_partner, state.event_partner)
    event_stamp = jnp.where(
        lower, jnp.where(from_p, collision_count[p], collision_count[k]), state.event_stamp)
    # The two rows' own minima (exact, so they replace whatever was there).
    for disk, tau, coll in ((k, tau_k, coll_k), (p, tau_p, coll_p)):
        m = jnp.argmin(tau).astype(jnp.int32)
        event_time = event_time.at[disk].set(tau[m])
        event_partner = event_partner.at[disk].set(m)
        event_stamp = event_stamp.at[disk].set(jnp.where(coll[m], collision_count[m], -1))

    min_sq = jnp.minimum(jnp.min(dsq_k), jnp.min(dsq_p))
    status = state.status
    status = jnp.where((status == Status.OK) & (min_sq < tol_sq), Status.OVERLAP, status)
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
        min_separation_sq=jnp.minimum(tally.min_separation_sq, min_sq),
        last_pair=jnp.where(valid, pair, tally.last_pair),
        thermal=thermal_tally,
        diffusion=tally.diffusion,
        speed_bins=speed_bins,
    )
    return state, tally


def run_chunk(scene: Scene):
    """``chunk(state, n_collisions, max_events) -> (state, tally)`` for one replica.

    Only what changes the compiled code is captured: the overlap tolerance,
    whether the scene has slices, the number of speed bins and of diffusion
    lags (thermal channels and diffusion are also seen in the state's pytree:
    a scene without them carries ``None`` and compiles none of that code).
    Shapes and dtype come from the state, the box length, thermal rates and
    sample interval travel in the state, ``n_collisions`` / ``max_events`` are
    traced, so scenes that differ only in numbers share one compilation.  A
    replica stops early with a non-OK status; one that spends ``max_events``
    events without reaching ``n_collisions`` gets ``Status.EVENT_BUDGET``.
    At the end of a chunk every disk's thermal flight is closed, so chunks
    tile the run exactly.
    """
    return _functions_for(*_static_key(scene))[0]


def run_sampled(scene: Scene):
    """``sampled(state, n_samples, max_events_per_sample) -> (state, tally)``.

    Advances the replica by ``n_samples`` sample intervals of simulated time
    (``state.diffusion.interval``), each ending exactly on the sample time,
    where the diffusion correlator takes its sample.  Needs a diffusion scene.
    """
    if not scene.diffusion:
        raise ValueError("run_sampled needs a scene with diffusion=True")
    return _functions_for(*_static_key(scene))[1]


def _static_key(scene: Scene):
    return (scene.tolerance, scene.slices > 0, scene.speed_bins,
            scene.diffusion_lags if scene.diffusion else 0)


_INT32_MAX = np.iinfo(np.int32).max


@functools.lru_cache(maxsize=None)
def _functions_for(tolerance: float, slices: bool, speed_bins: int, lags: int):
    def advance(state, tally, collision_limit, event_limit, duration):
        """Events until a limit or until the next event lies beyond ``duration``
        from the start of this call; then drift to exactly ``duration`` if finite."""
        start = tally.elapsed

        def cond(carry):
            st, ta = carry
            remaining = duration - (ta.elapsed - start)
            return ((st.status == Status.OK) & (ta.collisions < collision_limit)
                    & (ta.events < event_limit) & (jnp.min(st.event_time) <= remaining))

        def body(carry):
            return _event(tolerance, *carry)

        state, tally = jax.lax.while_loop(cond, body, (state, tally))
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
        return state, tally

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

    return chunk, sampled


def as_numpy(tree):
    """Device pytree -> NumPy pytree (host copies)."""
    return jax.tree_util.tree_map(np.asarray, tree)
