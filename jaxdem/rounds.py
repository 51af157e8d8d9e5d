"""Many events at once in one large replica: rounds of provably independent events.

Contract
--------
``run(cfg, state, n_collisions, max_events) -> (state, ChunkTally)`` is the chunk of
one replica (the same inputs, outputs and semantics as the one-replica event loop of
:mod:`jaxdem.engine`) for a scene with ``Scene(parallel_events=K)``: any scene
searched in a cell grid (:mod:`jaxdem.cells`): a periodic box at rest, under
Lees-Edwards shear (the strips that move with the flow) or a channel between walls
(flat, bumpy, moving, thermal walls, a vibrating floor, gravity), with any collision law
(restitution, the TC model, roughness, disks of their own sizes and masses) and
every observer, in chunks of collisions or in sample intervals (flights, virial,
dissipation, thermal channels, stress, speed bins; diffusion, transport,
profiles).  Each iteration of its ``lax.while_loop`` (a
*round*) takes up to K pending events of the replica at once, as K lanes of one
vector computation, and commits the ones that provably come next in the
sequential order.  It takes **exactly the collisions of the sequential engine, in
the same order, bit for bit** (positions, velocities, spins, event times,
collision counts; only sums over events, such as the flight lengths, are summed in
another order), checked in ``tests/test_rounds.py`` against the sequential cells
engine and the NumPy oracle.  The exceptions are disks of their own sizes and
masses, shear and a vibrating floor: there the two programs round some events'
arithmetic (the masses, the sliding images, the floor's sin and cos) differently in the last bit (XLA:CPU fuses and
contracts multiply-adds into FMAs per program), so their runs are the same
collisions until the gas's chaos has grown such an ulp (first seen after ~700
collisions of a mixture at N = 1024; under shear positions are 1e-12 apart after
2N collisions at N = 2048, with the same events).  ``EngineConfig`` decides it:
nothing else changes.

The physics is the engine's, called on K lanes: the pair update
(``engine._kicked_rows``), the collision law, the cell rows, escapes and stamps
(``engine._cell_entries``, ``engine._new_stamps``), the observers' ``on_event``.
This module only chooses the lanes, proves them independent, and moves data.

Observers.  One that only adds per-event terms to its accumulators
(``Observer.lanes``: flights, virial) runs on the K lanes at once, its lanes summed
at the end of the chunk.  Every other one has a carry of its own (a time integral
since its last event, per-disk thermal states, bins) and is called once per
committed event, in the sequential order, with the one-replica engine's context
(``_fold_events``), so its state and tallies are the sequential engine's.  An
observer that flags the replica (the inelastic collapse) ends the round after that
event, where the sequential engine stops.

Sample intervals (``n_samples``, the engine's sampled chunk): an event after the
sample time blocks its lane (it waits for the next interval), a round's limits
stop at the engine's clock resets (every SAMPLED_BLOCK events in small boxes,
N/16 in large ones, restarting at each sample), and at the sample time every disk
is advanced to it and the observers take their samples (``at_sample``), as in
the engine.

A round
-------
1. *Selection.*  The queue is kept as block minima.  With a threshold
   tau = t_min + Delta, the blocks whose minimum is <= tau (the first KB of them)
   are gathered, and their entries <= tau (the first K) become the lanes, each with
   its disk k, time t and rank (its position in the order (t, k) of the sequential
   engine's argmin: earliest time, then lowest disk).  Every entry that was not
   taken is either > tau or was dropped for lack of room; ``t_drop`` is the
   earliest dropped one.  Both stages keep the first blocks and entries in disk
   order, so every dropped entry belongs to a higher disk than every lane: a lane
   with t_j = t_drop still precedes every dropped entry in (t, k) order.  Delta
   adapts so that about K/2 entries fall below tau; any Delta gives the same
   collisions.
2. *Which lanes are events, and which are independent.*  Every lane's event is
   first computed as the sequential engine would take it now (the collision law,
   the pair's new rows, the cells its two disks are binned in next).  A lane whose
   disk's entry an earlier lane rewrites (the twin entry of a predicted collision,
   held by its partner) is no event: the sequential engine replaces that entry
   before it could pop it.  (Only where the rewriting lane is itself no such lane;
   a longer chain is cut.)  A lane's event touches its two disks k, p (p = k for an
   escape): it moves them, re-bins them (it *writes* their bin cells and new
   cells), and computes their rows over the 3 x 3 cells around their new cells
   (it *reads* those cells' member slots and disks).  Two lanes that share no disk
   and whose writes lie more than one cell from the other's new cells (periodic
   Chebyshev distance > 1) read nothing the other writes, so each one's outcome is
   the same whether the other's event comes before it, after it, or at the same
   time.  (A disk binned in a cell is in every row that reads that cell, so the
   disks are covered by the cells.)  Two maps of the grid, written by the lanes in
   order, find these conflicts in O(K).  Lane j is *processed* if every earlier
   event of the round is, none of them conflicts with it, t_j <= t_drop, and the
   chunk's limits (collisions asked for, event budget, next clock reset) leave
   room for it.
3. *Order.*  All processed lanes are computed at once; each yields its two new
   entries.  The sequential engine, after the events of ranks < j, pops next the
   earliest of: the untaken entries (> tau >= t_j, or dropped: >= t_drop >= t_j and of
   a higher disk where equal), the lanes of
   rank > j (later in (t, k) order), and the new entries of ranks < j.  So it pops
   lane j next iff every new entry of an earlier lane is > t_j (ties are cut:
   conservative), and what lane j reads is untouched by them (step 2), so it takes
   the same event with the same numbers.  The round *commits* the
   processed lanes up to the first that fails this (and up to the first that flags
   its replica, where the sequential engine stops); the earliest lane always
   commits unless the chunk is done or the selection dropped the global minimum
   (then Delta shrinks fourfold; ``STALL_ROUNDS`` such rounds in a row flag the
   replica ``Status.NO_PROGRESS`` instead of spinning).  The processed lanes after the cut are
   undone: their disks' old rows and member slots are written back (nobody else
   touched them: step 2) and their entries are never written.
Under shear a row reads its own strip's 3 cells and a window of
``cells.SHEAR_COLUMNS`` cells in each neighbour strip, which is not a symmetric
block, so the second map holds what each lane *reads* (not its new cells): lane j
conflicts with an earlier lane that writes a cell j reads or writes, or reads a
cell j writes.  Lanes bin and read exactly as ``engine._cell_entries`` does (the
image in the cell, in its strip's frame); the clock reset is the engine's sheared
one (the sliding images' wrap, the crossing velocity, the offset, and the strips'
relabelling where delta wrapped).

Between walls a wall contact is a lane of its own (disk k with itself as partner,
like an escape: it writes k's cells and reads the cells around k), computed with
the engine's wall law (``engine._wall_kick``) and each disk's wall time
(``boundary.disk_event``) in its new entry; the clock reset follows the parabolas
under gravity and advances sliding bumps and a vibrating floor, as the engine's.

4. The committed lanes' entries and block minima are written; the clock is the
   last committed event's time.  Clock resets come at the same event counts as in
   the sequential engine (the limits in step 2 stop a round there), so positions
   are advanced and wrapped at the same times with the same arithmetic.

Events per round: events close in time are close in space too (a collision makes
its neighbours' entries stale, and those come next), so a round ends at the first
conflict sooner than for independent positions: measured 11 at N = 4096 (K = 32),
24-33 at 16 384 and 27-67 at 65 536 (K = 64-256), nu = 0.6 (``tests/test_rounds.py``,
``scripts/bench_cells.py --parallel-events``).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp

from . import cells as _cells
from . import events
from .layout import SINGLE, disk_fields, rows
from .status import Status, merge_status

__all__ = ["run", "lanes_block"]

#: Entries a round selects per event it may process (about half of them are the
#: twin entries of collisions, superseded; of the rest the first conflict ends the
#: round): the cheap part (selection, order, conflicts) runs on this many lanes, the
#: re-binning and the rows on ``parallel_events``.
SELECTED_PER_EVENT = 2
_OOB = 2 ** 30          # a scatter index past every array: the write is dropped
#: Rounds in a row that may commit nothing before the replica is flagged
#: ``Status.NO_PROGRESS``.  A round commits nothing only where its selection dropped
#: the earliest entry (Delta too wide), and each such round shrinks Delta fourfold:
#: 200 of them shrink it 4^200 ~ 1e120 times, far past the gap between any two
#: float64 entry times, so with the proof above this never fires.  It turns a
#: violation of the proof (a hang: the tie bug once spun a channel forever) into a
#: flagged replica.
STALL_ROUNDS = 200


def _may_go(t, t_drop):
    """A lane at time ``t`` may be an event of the round when no dropped entry comes
    before it: t <= t_drop (every dropped entry is of a higher disk than every lane,
    so a tie goes to the lane; with t < t_drop, more than 2K entries tied at the
    earliest time left no lane that could go)."""
    return t <= t_drop


def lanes_block(n_disks: int, lanes: int) -> int:
    """Entries per block of the rounds' queue: a power of two near sqrt(N / K), so
    that the block minima (N / block) and the gathered blocks (K x block) are alike."""
    return max(8, 2 ** int(round(0.5 * math.log2(max(1.0, n_disks / lanes)))))


def _places(mask):
    """For each element of the 1-D ``mask``, how many True elements precede it: the
    compaction's target slots, from 32-bit words and their population counts (a
    prefix sum over n/32 words; XLA:CPU's prefix sum over n costs ~5 ns per element)."""
    n = mask.shape[0]
    words = jnp.pad(mask, (0, -n % 32)).reshape(-1, 32).astype(jnp.uint32)
    bits = jnp.left_shift(jnp.uint32(1), jnp.arange(32, dtype=jnp.uint32))
    words = jnp.sum(words * bits, axis=1, dtype=jnp.uint32)       # distinct bits: the OR
    counts = jax.lax.population_count(words).astype(jnp.int32)
    before_word = jnp.cumsum(counts) - counts
    below = jax.lax.population_count(words[:, None] & (bits - 1)[None]).astype(jnp.int32)
    return (before_word[:, None] + below).reshape(-1)[:n]


def _around(cell, per_side):
    """The 3 x 3 cells around ``cell`` (*S) -> (9, *S) (periodic, row-major, y slow)."""
    cx, cy = cell % per_side, cell // per_side
    return jnp.stack([((cy + dy) % per_side) * per_side + (cx + dx) % per_side
                      for dy in (-1, 0, 1) for dx in (-1, 0, 1)])


def _fold_events(observers, ctx_one, ev, count, acc, carries):
    """The ``observers``' ``on_event`` for the first ``count`` lanes of the round's
    events ``ev`` (lanes last, in the sequential order), one event at a time as the
    one-replica engine calls them (``ctx_one``); stops after an event that flags the
    replica.  Returns (acc, carries, events taken)."""
    def more(loop):
        i, acc, _ = loop
        return (i < count) & (acc["status"] == Status.OK)

    def one(loop):
        i, acc, carries = loop
        e = jax.tree_util.tree_map(lambda x: x[..., i], ev)
        acc = dict(acc)
        out = []
        for observer, carry_o in zip(observers, carries):
            acc, carry_o = observer.on_event(ctx_one, e, acc, carry_o)
            out.append(carry_o)
        return i + 1, acc, tuple(out)

    taken, acc, carries = jax.lax.while_loop(more, one, (jnp.zeros((), jnp.int32), acc,
                                                         carries))
    return acc, carries, taken


def run(cfg, state, n_collisions, max_events, n_samples=None):
    """The chunk of one replica in rounds of ``cfg.parallel_events`` lanes (with
    ``n_samples``: that many sample intervals, ``max_events`` events at most in each,
    as the engine's sampled chunk)."""
    from .engine import (ChunkTally, Event, LoopContext, REBASE_EVERY, EVENTS_PER_RESET_DISKS,
                         LARGE_SAMPLED_MIN_DISKS, SAMPLED_BLOCK, Shift, _COUNT, _PARTNER,
                         _SLOT, _STAMP, _binned_motion, _cell_entries, _kicked_rows,
                         _new_stamps, _wall_event, _with_wall_entries, _with_wall_kick)

    width = cfg.parallel_events            # events a round processes at most
    lanes = SELECTED_PER_EVENT * width     # entries it looks at
    boundary, law, grid = cfg.boundary, cfg.law, cfg.cells
    dtype = state.position.dtype
    n = state.position.shape[0]
    cap, per_side = grid.capacity, grid.per_side
    fields = disk_fields(law.rotates, law.sized)
    width_f = len(fields)                  # F's columns in use (<= 8: 5, spin, radius, 1/m)
    g = boundary.geometry(state.box_length.astype(dtype), 2.0 * jnp.max(state.radius).astype(
        dtype) if law.sized else 1.0)
    sheared = boundary.shears
    if sheared:
        # the images' offset at the last clock reset rides in the carry ("offset")
        g = g._replace(shear_speed=state.shear_speed.astype(dtype))
    walled = boundary.disk_event_kinds > 0
    sliding = walled and boundary.slides       # bump rows that move: their shifts ride along
    vibrating = walled and boundary.vibrates   # a floor that moves: its phase rides along
    falling = walled and boundary.gravity
    if walled:
        g = g._replace(walls=state.walls.astype(dtype))
    cg = _cells.cell_geometry(grid, g.box_length, g.reach)
    tol_sq = state.overlap_tol_sq.astype(dtype)
    tol_length = 1.0 - jnp.sqrt(tol_sq)            # a wall overlap's tolerance, in d
    # Observers that only sum per-event terms run on the round's lanes; the others
    # (a carry of their own: thermal channels, stress, dissipation, ...) once per
    # committed event, in the sequential order, as in the one-replica engine (ctx_one).
    observers = tuple(o for o in cfg.observers if o.lanes)
    folded = tuple(o for o in cfg.observers if not o.lanes)
    ctx = LoopContext(SINGLE, boundary, dtype, (width,), n, g, g)
    ctx_one = LoopContext(SINGLE, boundary, dtype, (), n, g, g)
    block = lanes_block(n, lanes)
    blocks = -(-n // block)
    picked = min(lanes, blocks)                  # KB: blocks gathered per round
    sampled = n_samples is not None
    # clock resets at the engine's event counts (in sample intervals: its blocks,
    # which restart at each sample)
    reset_every = (SAMPLED_BLOCK if sampled and n < LARGE_SAMPLED_MIN_DISKS
                   else max(REBASE_EVERY, n // EVENTS_PER_RESET_DISKS))

    # The disks as (N, 8) rows, padded to one 64-byte cache line each: a row of
    # candidates reads 72 scattered disks, and (C, N) arrays would cost 4 lines each
    # (the rows' kernel is bound by these misses: 25 ns per candidate at N = 65 536).
    columns = [state.position[:, 0], state.position[:, 1], state.velocity[:, 0],
               state.velocity[:, 1], -state.flight_age]
    if law.rotates:
        columns.append(state.angular_velocity.astype(dtype))
    if law.sized:
        columns += [state.radius.astype(dtype), state.inv_mass.astype(dtype)]
    F = jnp.stack(columns + [jnp.zeros_like(state.flight_age)] * (8 - width_f), axis=1)
    ET = jnp.concatenate([state.event_time, jnp.full(blocks * block - n, jnp.inf, dtype)])
    I = jnp.stack([state.event_partner, state.event_stamp, state.collision_count,
                   state.cell_slot])
    lane_acc = {}
    for observer in observers:
        for name in observer.float_fields:
            lane_acc[name] = jnp.zeros(width, dtype)
        for name in observer.int_fields:
            lane_acc[name] = jnp.zeros(width, jnp.int32)
    obs = tuple(o.init(ctx, state) for o in observers)
    start = {}
    for observer in folded:
        start.update(observer.initial_fields(ctx_one, state))
    one_acc = {name: start.get(name, jnp.zeros((), dtype)).astype(dtype)
               for o in folded for name in o.float_fields}
    one_acc.update({name: start.get(name, jnp.zeros((), jnp.int32)).astype(jnp.int32)
                    for o in folded for name in o.int_fields})
    obs_one = tuple(o.init(ctx_one, state) for o in folded)
    finite = jnp.isfinite(state.event_time)
    mean_entry = (jnp.sum(jnp.where(finite, state.event_time, 0.0))
                  / jnp.maximum(jnp.sum(finite), 1))
    zero, izero = jnp.zeros((), dtype), jnp.zeros((), jnp.int32)
    carry = dict(F=F, ET=ET, I=I, members=state.cell_members,
                 Bm=jnp.min(ET.reshape(blocks, block), axis=1), lanes=lane_acc, obs=obs,
                 one_acc=one_acc, obs_one=obs_one,
                 map_w=jnp.zeros(grid.n_cells, jnp.int64),     # int64: the marks grow
                 map_n=jnp.zeros(grid.n_cells, jnp.int64),     # with the rounds
                 **(dict(offset=state.image_offset.astype(dtype)) if sheared else {}),
                 **(dict(bumps=state.bump_offset.astype(dtype)) if sliding else {}),
                 **(dict(phase=state.wall_phase.astype(dtype)) if vibrating else {}),
                 clock=zero, elapsed=zero, min_sq=jnp.full((), jnp.inf, dtype),
                 delta=(0.5 * lanes / n) * mean_entry.astype(dtype),
                 status=state.status, collisions=izero, events=izero, rounds=izero,
                 idle=izero,
                 pair_i=izero - 1, pair_j=izero - 1, next_reset=izero + reset_every,
                 **(dict(limit=izero + max_events, deadline=zero) if sampled else {}))
    if sampled:
        interval = next(s for s in (state.diffusion, state.transport, state.profiles)
                        if s is not None).interval.astype(dtype)
    sign_w = jnp.array([1.0, -1.0], jnp.float64)[:, None]
    slots = jnp.arange(width, dtype=jnp.int32)
    earlier = slots[:, None] < slots[None]               # (s', s): s' comes first

    def pending(c):
        go = ((c["status"] == Status.OK) & (c["collisions"] < n_collisions)
              & (c["events"] < (c["limit"] if sampled else max_events)))
        if sampled:      # an entry before the sample time (a NaN one too: flagged)
            go = go & ~(jnp.min(c["Bm"]) > c["deadline"])
        return go

    def select(c):
        """The lanes: (disk, time, filled) (K,) and the earliest entry left out."""
        Bm, ET = c["Bm"], c["ET"]
        t_min = jnp.min(Bm)
        tau = t_min + c["delta"]
        chosen = Bm <= tau
        at = _places(chosen)
        kept = chosen & (at < picked)
        t_drop = jnp.min(jnp.where(chosen & ~kept, Bm, jnp.inf))
        which = jnp.full(picked, blocks, jnp.int32).at[jnp.where(kept, at, _OOB)].set(
            jnp.arange(blocks, dtype=jnp.int32))
        E = ET.reshape(blocks, block)[jnp.minimum(which, blocks - 1)]       # (KB, block)
        disk = which[:, None] * block + jnp.arange(block, dtype=jnp.int32)[None]
        take = ((which[:, None] < blocks) & (E <= tau) & (disk < n)).ravel()
        at = _places(take)
        kept = take & (at < lanes)
        t_drop = jnp.minimum(t_drop, jnp.min(jnp.where(take & ~kept, E.ravel(), jnp.inf)))
        slot = jnp.where(kept, at, _OOB)
        k = jnp.full(lanes, n, jnp.int32).at[slot].set(disk.ravel())
        t = jnp.full(lanes, jnp.inf, dtype).at[slot].set(E.ravel())
        return k, t, k < n, t_drop, jnp.sum(take), t_min

    def one_round(c):
        k, t, filled, t_drop, taken, t_min = select(c)
        F, I, members = c["F"], c["I"], c["members"]
        # i before j in the sequential engine's (time, disk) order
        before = (filled[:, None] & ((t[:, None] < t[None]) | ((t[:, None] == t[None])
                                                               & (k[:, None] < k[None]))))
        ks = jnp.minimum(k, n - 1)
        gk = I[:, ks]
        p = gk[_PARTNER]
        pair = jnp.stack([ks, p])                                            # (2, K)
        old = jnp.moveaxis(F[pair][..., :width_f], -1, 0)                    # (C, 2, K)
        old_i = I[:, pair]                                                   # (4, 2, K)
        contact = filled & events.is_contact(gk[_STAMP], old_i[_COUNT][1])
        # the event of every lane, as the sequential engine takes it (its functions)
        o = rows(old, fields)
        clock = jnp.where(filled, t, 0.0)
        when = jnp.where(contact, clock, 0.0)
        g_reset = g._replace(image_offset=c["offset"]) if sheared else g
        if sliding:
            g_reset = g._replace(bump_offset=c["bumps"])
        if vibrating:
            g_reset = g_reset._replace(wall_phase=c["phase"])
        dvx_pair, dvy_pair = o.vx[1] - o.vx[0], o.vy[1] - o.vy[0]
        rx, ry, dvx_image, _ = boundary.image(boundary.at_clock(g_reset, when),
                                              (o.x[1] - o.x[0]) + dvx_pair * when,
                                              (o.y[1] - o.y[0]) + dvy_pair * when, dvx_pair,
                                              dvy_pair)
        o_law = o
        if sheared:     # the law sees the velocity of p's image in contact (as the engine)
            o_law = o._replace(vx=jnp.stack([o.vx[0], o.vx[0] + dvx_image]))
        kick, record = law.collide(rx, ry, o_law, contact, state.law,
                                   (clock - o.flight_start) if law.needs_age else None)
        jx_w, jy_w, sign, moved = kick.jx, kick.jy, sign_w, contact
        spin_w = kick.spin if law.rotates else None
        wall = changed = wall_contact = None
        if walled:
            # a wall contact of k rides on the pair update, as in the engine
            wall, wall_kind = _wall_event(boundary, gk[_STAMP], filled)
            jx_w, jy_w, sign, spin_w, moved, changed, wall_contact = _with_wall_kick(
                boundary, boundary.at_clock(g_reset, clock), law, state.law, o, kick, contact,
                wall, wall_kind, clock, sign_w, spin_w)
        new, jx, jy = _kicked_rows(law, o, kick, jx_w, jy_w, sign, spin_w, moved, clock)
        new, clock = jax.lax.optimization_barrier((new, clock))
        nr = rows(new, fields)
        # step 2: which lanes are independent.  A lane writes its disks' bin cells and
        # new cells (and the disks), and reads the cells within one of its new cells.
        # binned as _cell_entries bins them; under shear a row reads its own strip's 3
        # cells and a window in each neighbour strip (cells.neighbour_slots)
        g_now = boundary.at_clock(g_reset, clock[None])
        x_now, y_now, _, _ = _binned_motion(grid, cg, boundary, g, g_now, nr, clock)
        new_cell = _cells.cell_of(grid, cg, x_now, y_now)                  # (2, K)
        writes = jnp.concatenate([old_i[_SLOT] // cap, new_cell])           # (4, K)
        if sheared:
            window = _cells.crossing_window(grid, cg, new_cell, g_now.image_offset,
                                            g.shear_speed)[0]
            reads = _cells.neighbour_slots(grid, new_cell, window).reshape(
                (-1, cap) + new_cell.shape)[:, 0] // cap                    # (13, 2, K)
            reads = reads.reshape((-1,) + new_cell.shape[1:])               # (26, K)
        shared = functools.reduce(jnp.logical_or, [pair[a][:, None] == pair[b][None]
                                                   for a in range(2) for b in range(2)])
        # A lane whose disk's entry an earlier lane rewrites is no event at all (the
        # sequential engine replaces that entry before it could pop it): the two
        # entries of a predicted collision, one in each disk, are the common case.
        # Superseded for sure where an earlier lane that rewrites it is itself no
        # such lane; a longer chain is cut (blocked) rather than decided.
        rewrites = before & ((pair[0][:, None] == ks[None]) | (pair[1][:, None] == ks[None]))
        rewritten = jnp.any(rewrites, axis=0)
        superseded = jnp.any(rewrites & ~rewritten[:, None], axis=0)
        lane = filled & ~superseded
        ahead = before & lane[:, None]             # i is an event of the round before j
        order = jnp.sum(ahead, axis=0, dtype=jnp.int32)   # j's place among the events
        room = jnp.minimum(c["limit"] if sampled else max_events, c["next_reset"]) - c["events"]
        collisions_before = jnp.sum(ahead & contact[:, None], axis=0, dtype=jnp.int32)
        # Conflicts through two maps of the grid (each cell: the earliest lane that
        # writes it, or whose new cell it is), read around each lane's new cells and
        # its written cells: O(K) work, not K x K pairs of cells.
        # A map holds (round + 1) (K + 1) - place: the largest is this round's earliest
        # lane, and anything below (round + 1) (K + 1) - K is an earlier round's (empty).
        place = jnp.where(lane, order, lanes)
        mark = (c["rounds"].astype(jnp.int64) + 1) * (lanes + 1) - place
        map_w = c["map_w"].at[jnp.where(lane[None], writes, _OOB)].max(
            jnp.broadcast_to(mark, writes.shape))
        if sheared:
            # the read sets are not the symmetric 3 x 3 blocks: a map of what each lane
            # reads beside the map of what it writes; an earlier lane conflicts if it
            # writes a cell this one reads or writes, or reads a cell this one writes
            map_n = c["map_n"].at[jnp.where(lane[None], reads, _OOB)].max(
                jnp.broadcast_to(mark, reads.shape))
            seen = jnp.maximum(jnp.max(map_w[jnp.concatenate([reads, writes])], axis=0),
                               jnp.max(map_n[writes], axis=0))
        else:
            map_n = c["map_n"].at[jnp.where(lane[None], new_cell, _OOB)].max(
                jnp.broadcast_to(mark, new_cell.shape))
            seen = jnp.maximum(jnp.max(map_w[_around(new_cell, per_side)], axis=(0, 1)),
                               jnp.max(map_n[_around(writes, per_side)], axis=(0, 1)))
        near = (seen > mark) | jnp.any(ahead & shared, axis=0)
        blocked = lane & ((rewritten & ~superseded) | near
                          | ~_may_go(t, t_drop) | (order >= room)
                          | (c["collisions"] + collisions_before >= n_collisions))
        if sampled:      # an event after the sample time waits for the next interval
            blocked = blocked | (lane & (t > c["deadline"]))
        first_blocked = jnp.min(jnp.where(blocked, order, lanes))
        active = (lane & (order < first_blocked) & (order < width)
                  & (c["status"] == Status.OK))
        # The processed lanes, in order, onto the `width` lanes of the heavy part (the
        # re-binning and the rows): slot s holds the event of place s in the round.
        source = jnp.full(width, lanes, jnp.int32).at[jnp.where(active, order, _OOB)].set(
            jnp.arange(lanes, dtype=jnp.int32))
        use = source < lanes
        take = lambda x: jnp.take(x, jnp.minimum(source, lanes - 1), axis=-1)
        ks, p, pair, old_i, t, clock = map(take, (ks, p, pair, old_i, t, clock))
        old, new, jx, jy = map(take, (old, new, jx, jy))
        o, nr = rows(old, fields), rows(new, fields)
        record = jax.tree_util.tree_map(take, record)
        rx, ry, contact = take(rx), take(ry), take(contact)
        at = jnp.where(use[None], pair, _OOB)
        valid = use & contact
        vi = valid.astype(jnp.int32)
        if walled:
            wall, changed = take(wall) & use, take(changed) & use[None]
            wall_contact = jax.tree_util.tree_map(take, wall_contact)
            wall_contact = wall_contact._replace(hit=wall_contact.hit & use)
        cnt_new = old_i[_COUNT] + (jnp.where(wall, 1, vi) if walled else vi)
        age = clock - o.flight_start
        ev = Event(k=ks, p=p, at=pair, active=use, valid=valid, clock=clock, old=o,
                   new=nr, record=record, age=age,
                   closed=(changed if walled else valid) & jnp.isfinite(age),
                   speed=jnp.sqrt(o.vx ** 2 + o.vy ** 2), rx=rx, ry=ry, changed=changed,
                   wall=wall_contact)
        F = F.at[at, :width_f].set(jnp.moveaxis(new, 0, -1))
        acc = dict(c["lanes"])
        obs = c["obs"]
        new_obs = []
        for observer, carry_o in zip(observers, obs):
            acc, carry_o = observer.on_event(ctx, ev, acc, carry_o)
            new_obs.append(carry_o)
        members, slot_new, overflow, smin, m, collision = _cell_entries(
            SINGLE, grid, cg, boundary, g, g_reset, None, fields, members, nr, pair,
            jnp.where(use[None], old_i[_SLOT], _OOB), clock, use, tol_sq, law.sized, n, F)
        stamp_new = _new_stamps(SINGLE, I, m, ks, p, cnt_new, collision)
        if walled:
            smin, m, stamp_new = _with_wall_entries(
                boundary, boundary.at_clock(g_reset, clock), nr, clock,
                nr.radius if law.sized else 0.5, tol_length, smin, m, stamp_new, pair)
        own_t = smin + clock[None]
        row_min = jnp.minimum(smin[0], smin[1])
        overlap = row_min < 0
        finite = jnp.isfinite(t) & jnp.isfinite(jx) & jnp.isfinite(jy)
        if law.rotates:
            finite = finite & jnp.isfinite(nr.spin[0]) & jnp.isfinite(nr.spin[1])
        lane_status = merge_status(jnp.zeros(width, jnp.int32), use & overlap, Status.OVERLAP)
        lane_status = merge_status(lane_status, use & ~finite & ~jnp.isposinf(t),
                                   Status.NON_FINITE)
        lane_status = merge_status(lane_status, use & jnp.isposinf(t), Status.NO_EVENT)
        lane_status = merge_status(lane_status, overflow, Status.CELL_OVERFLOW)
        flagged = use & (lane_status != Status.OK)

        # step 3: commit up to the first slot an earlier slot's new entry precedes
        # (or that follows a slot which flagged the replica: the sequential engine
        # stops there); slots are in the round's order, so "earlier" is s' < s
        first = jnp.where(use, jnp.minimum(own_t[0], own_t[1]), jnp.inf)
        precedes = earlier & ((first[:, None] <= t[None]) | flagged[:, None])
        preceded = use & jnp.any(precedes, axis=0)
        cut = jnp.min(jnp.where(preceded, slots, width))
        one_acc, obs_one = c["one_acc"], c["obs_one"]
        if folded:
            # the observers with a carry, once per event in the round's (the sequential)
            # order; one that flags the replica (an inelastic collapse) ends the round
            # after that event, where the sequential engine stops
            one_acc, obs_one, cut = _fold_events(
                folded, ctx_one, ev, jnp.sum(use & (slots < cut), dtype=jnp.int32),
                dict(one_acc, status=c["status"]), obs_one)
            fold_status = one_acc.pop("status")
        commit = use & (slots < cut)
        undo = use & ~commit
        back = jnp.where(undo[None], pair, _OOB)
        F = F.at[back, :width_f].set(jnp.moveaxis(old, 0, -1))
        members = members.at[jnp.where(undo[None], slot_new, _OOB)].set(n)
        members = members.at[jnp.where(undo[None], old_i[_SLOT], _OOB)].set(pair)
        at_c = jnp.where(commit[None], pair, _OOB)
        ET = c["ET"].at[at_c].set(own_t)
        I = I.at[:, at_c].set(jnp.stack([m, stamp_new, cnt_new, slot_new]))
        touched = jnp.where(commit[None], pair // block, _OOB).ravel()
        Bm = c["Bm"].at[touched].set(jnp.min(
            ET.reshape(blocks, block)[jnp.minimum(touched, blocks - 1)], axis=1))
        acc = {name: jnp.where(commit, acc[name], c["lanes"][name]) for name in acc}

        committed = jnp.sum(commit, dtype=jnp.int32)
        clock_new = jnp.where(committed > 0, jnp.max(jnp.where(commit, t, -jnp.inf)),
                              c["clock"])
        last = jnp.max(jnp.where(commit & valid, slots, -1))
        is_last = commit & valid & (slots == last)
        pick = lambda x, default: jnp.where(
            last >= 0, jnp.sum(jnp.where(is_last, x, 0), dtype=jnp.int32), default)
        status = jnp.where(jnp.any(commit & flagged),
                           jnp.sum(jnp.where(commit & flagged, lane_status, 0), dtype=jnp.int32),
                           c["status"])
        if folded:        # an observer's flag comes first at its event, as in the engine
            status = jnp.where(fold_status != Status.OK, fold_status, status)
        status = merge_status(status, jnp.isnan(t_min), Status.NON_FINITE)
        idle = jnp.where(committed > 0, 0, c["idle"] + 1)        # rounds in a row with none
        status = merge_status(status, idle >= STALL_ROUNDS, Status.NO_PROGRESS)
        # Delta: about K/2 entries below tau next time; shrink fast where nothing came
        grow = jnp.clip(0.5 * lanes / jnp.maximum(taken, 1).astype(dtype), 0.5, 2.0)
        delta = c["delta"] * jnp.where(committed > 0, grow, 0.25)
        min_sq = jnp.minimum(c["min_sq"], jnp.min(jnp.where(
            commit, jnp.minimum(jnp.where(valid, record.dist_sq, jnp.inf),
                                jnp.where(overlap, row_min + 2.0, jnp.inf)), jnp.inf)))
        return dict(c, F=F, ET=ET, I=I, members=members, Bm=Bm, map_w=map_w, map_n=map_n,
                    lanes=acc, obs=tuple(new_obs), one_acc=one_acc, obs_one=obs_one,
                    clock=clock_new, elapsed=c["elapsed"] + (clock_new - c["clock"]),
                    min_sq=min_sq, delta=delta, status=status.astype(jnp.int32),
                    collisions=c["collisions"] + jnp.sum(commit & valid, dtype=jnp.int32),
                    events=c["events"] + committed, rounds=c["rounds"] + 1, idle=idle,
                    pair_i=pick(jnp.minimum(ks, p), c["pair_i"]),
                    pair_j=pick(jnp.maximum(ks, p), c["pair_j"]))

    def rebase(c):
        """The sequential engine's clock reset (periodic box), at the same event count."""
        clock = c["clock"]
        F = c["F"]
        vx, offset_now, more = F[:, 2], None, {}
        if sheared:
            # the engine's sheared reset: wrapped through the sliding images (a disk
            # crossing the top or bottom gains -/+ gamma L in u_x), the offset advanced,
            # and where delta wrapped by k L the strips' labels moved (cells.roll_strips)
            g_then = g._replace(image_offset=c["offset"])
            g_now = boundary.at_clock(g_then, clock)
            offset_now = g_now.image_offset
            x, y, sx, sy = boundary.wrap(g_now, F[:, 0] + F[:, 2] * clock,
                                         F[:, 1] + F[:, 3] * clock)
            vx = boundary.crossing_velocity(g_now, vx, sy)
            wraps = jnp.floor(offset_now * g.inv_box).astype(jnp.int32)
            members, slots = jax.lax.cond(
                wraps != 0, lambda t: _cells.roll_strips(grid, t[0], t[1], wraps),
                lambda t: t, (c["members"], c["I"][_SLOT]))
            more = dict(offset=boundary.advance_offset(g_then, clock), members=members,
                        I=c["I"].at[_SLOT].set(slots))
        elif falling:
            y_fall, vy = boundary.fall(g, F[:, 1], F[:, 3], clock)
            x, y, sx, sy = boundary.wrap(g, F[:, 0] + F[:, 2] * clock, y_fall)
        else:
            x, y, sx, sy = boundary.wrap(g, F[:, 0] + F[:, 2] * clock, F[:, 1] + F[:, 3] * clock)
        if sliding:
            more["bumps"] = boundary.advance_bumps(g._replace(bump_offset=c["bumps"]), clock)
        if vibrating:
            more["phase"] = boundary.advance_phase(g._replace(wall_phase=c["phase"]), clock)
        obs_one = c["obs_one"]
        if folded:
            shift = Shift(clock, sx, sy, rows(F[:, :width_f].T, fields), offset_now)
            obs_one = tuple(o.on_rebase(ctx_one, carry_o, shift)
                            for o, carry_o in zip(folded, obs_one))
        F = jnp.concatenate([jnp.stack([x, y, vx, vy if falling else F[:, 3],
                                        F[:, 4] - clock], axis=1), F[:, 5:]], axis=1)
        if sampled:
            more["deadline"] = c["deadline"] - clock
        return dict(c, F=F, ET=c["ET"] - clock, Bm=c["Bm"] - clock, clock=jnp.zeros_like(clock),
                    next_reset=c["next_reset"] + reset_every, obs_one=obs_one, **more)

    def segment(c):
        c = jax.lax.while_loop(lambda c: pending(c) & (c["events"] < c["next_reset"]),
                               one_round, c)
        return rebase(c)

    if not sampled:
        c = jax.lax.while_loop(pending, segment, carry)
        status = merge_status(c["status"], c["collisions"] < n_collisions, Status.EVENT_BUDGET)
    else:
        def one_sample(_, c):
            # the engine's sample interval: the events before the sample time, then
            # every disk advanced to it exactly and the observers' samples
            c = dict(c, limit=c["events"] + max_events, deadline=interval,
                     next_reset=c["events"] + reset_every)
            c = jax.lax.while_loop(pending, segment, c)
            reached = jnp.min(c["Bm"]) > c["deadline"]
            status = merge_status(c["status"], ~reached, Status.EVENT_BUDGET)
            ok = status == Status.OK
            clock = jnp.where(ok, c["deadline"], c["clock"])
            c = rebase(dict(c, status=status, clock=clock,
                            elapsed=c["elapsed"] + (clock - c["clock"])))
            view = rows(c["F"][:, :width_f].T, fields)
            return dict(c, obs_one=tuple(o.at_sample(ctx_one, carry_o, view, ok)
                                         for o, carry_o in zip(folded, c["obs_one"])))

        c = jax.lax.fori_loop(0, n_samples, one_sample, carry)
        status = c["status"]
    F = c["F"][:, :width_f].T
    finite = jnp.all(jnp.isfinite(F[:4]))
    if law.rotates:
        finite = finite & jnp.all(jnp.isfinite(F[fields.index("spin")]))
    status = merge_status(status, ~finite, Status.NON_FINITE)
    acc = {"clock": c["clock"], "elapsed": c["elapsed"], "collisions": c["collisions"],
           "events": c["events"], "status": status,
           **{name: jnp.sum(v) for name, v in c["lanes"].items()}, **c["one_acc"]}
    view = rows(F, fields)
    state_fields, tally_fields = {}, {}
    for observer, carry_o, context in (list(zip(observers, c["obs"], [ctx] * len(observers)))
                                       + list(zip(folded, c["obs_one"],
                                                  [ctx_one] * len(folded)))):
        s_part, t_part = observer.finish(context, carry_o, acc, view)
        state_fields.update(s_part)
        tally_fields.update(t_part)
    I = c["I"]
    if law.rotates:
        state_fields["angular_velocity"] = F[fields.index("spin")].astype(
            state.angular_velocity.dtype)
    if sheared:
        state_fields["image_offset"] = c["offset"].astype(state.image_offset.dtype)
    if sliding:
        state_fields["bump_offset"] = c["bumps"].astype(state.bump_offset.dtype)
    if vibrating:
        state_fields["wall_phase"] = c["phase"].astype(state.wall_phase.dtype)
    out = state._replace(
        position=jnp.stack([F[0], F[1]], axis=-1), velocity=jnp.stack([F[2], F[3]], axis=-1),
        event_time=c["ET"][:n], event_partner=I[_PARTNER], event_stamp=I[_STAMP],
        collision_count=I[_COUNT], flight_age=-F[4], status=status.astype(jnp.int32),
        cell_members=c["members"], cell_slot=I[_SLOT], **state_fields)
    tally = ChunkTally(elapsed=c["elapsed"], collisions=c["collisions"], events=c["events"],
                       min_separation_sq=c["min_sq"],
                       last_pair=jnp.stack([c["pair_i"], c["pair_j"]]), rounds=c["rounds"],
                       **tally_fields)
    return out, tally
