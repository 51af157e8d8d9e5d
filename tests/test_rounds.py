"""Rounds of parallel events (Scene(parallel_events=K), jaxdem.rounds) against the
sequential cells engine (bit for bit) and the NumPy oracle."""

import jax
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import Status, initial
from jaxdem.reference import reference_run


def _melted(scene, collisions, seed=1):
    """A state of ``scene`` after ``collisions`` sequential collisions from a lattice."""
    rng = np.random.default_rng(seed)
    pos = initial.initial_positions(scene.n_disks, scene.box_length, rng)
    vel = initial.hunt_velocities(scene.n_disks, rng)
    state = jd.init_state(scene, pos, vel)
    if collisions:
        state, _ = jax.jit(jd.run_chunk(scene))(state, collisions, 100 * collisions)
    return state


def _both_engines(n, nu, lanes=16, **kw):
    """The sequential cells chunk and the rounds chunk of one scene, and a state
    melted by 2N sequential collisions (seed 2's ensemble)."""
    sequential = jd.Scene(n, nu, neighbours="cells", **kw)
    parallel = jd.Scene(n, nu, neighbours="cells", parallel_events=lanes, **kw)
    one, rounds = jax.jit(jd.run_chunk(sequential)), jax.jit(jd.run_chunk(parallel))
    states, _ = jd.initial_ensemble(sequential, 1, seed=2)
    start, _ = one(jax.tree_util.tree_map(lambda x: x[0], states), 2 * n, 200 * n)
    return one, rounds, start


_EXACT = ("position", "velocity", "event_time", "event_partner", "event_stamp",
          "collision_count", "flight_age", "cell_members", "cell_slot", "status")


def _assert_same_run(a, ta, b, tb):
    for name in _EXACT:
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)),
                                      err_msg=name)
    for name in ("collisions", "events", "flights", "last_pair"):
        np.testing.assert_array_equal(np.asarray(getattr(ta, name)), np.asarray(getattr(tb, name)),
                                      err_msg=name)
    for name in ("elapsed", "flight_length", "virial", "min_separation_sq"):
        # sums over events, added in another order
        np.testing.assert_allclose(np.asarray(getattr(tb, name)), np.asarray(getattr(ta, name)),
                                   rtol=1e-12, err_msg=name)


@pytest.mark.default_codegen
@pytest.mark.parametrize("n,nu,lanes", [(2048, 0.6, 32), (1024, 0.15, 16)],
                         ids=["dense", "dilute-escapes"])
def test_rounds_take_the_sequential_collisions_bit_for_bit(n, nu, lanes):
    """Two chunks (a chunk boundary, and a dozen clock resets in each) from a melted
    state: every position, velocity, entry, count and member slot is the same bit
    for bit as one event per iteration, and the rounds did take many events at
    once (the dense box: superseded twin entries and cell conflicts; the dilute
    one: mostly escapes)."""
    sequential = jd.Scene(n, nu, neighbours="cells")
    parallel = jd.Scene(n, nu, neighbours="cells", parallel_events=lanes)
    assert parallel.cell_grid == sequential.cell_grid
    start = _melted(sequential, 4 * n)
    one, rounds = jax.jit(jd.run_chunk(sequential)), jax.jit(jd.run_chunk(parallel))
    a, b = start, start
    taken = 0
    for _ in range(2):
        a, ta = one(a, 2 * n, 100 * n)
        b, tb = rounds(b, 2 * n, 100 * n)
        _assert_same_run(a, ta, b, tb)
        assert int(ta.collisions) == 2 * n and int(a.status) == Status.OK
        assert tb.rounds is not None and ta.rounds is None
        taken += int(tb.events) / int(tb.rounds)
    assert taken / 2 > 3.0


def _tied_horizons(state):
    """Every tenth disk (103 of 1024) holds a horizon at the earliest entry's time:
    more ties at the earliest time than the 2K entries a round selects."""
    tie = np.arange(0, state.position.shape[0], 10)
    et, partner, stamp = (np.asarray(x).copy() for x in (state.event_time,
                                                         state.event_partner,
                                                         state.event_stamp))
    et[tie], partner[tie], stamp[tie] = et.min(), tie, jd.events.HORIZON
    return state._replace(event_time=jax.numpy.asarray(et),
                          event_partner=jax.numpy.asarray(partner),
                          event_stamp=jax.numpy.asarray(stamp))


@pytest.mark.default_codegen
def test_more_ties_at_the_earliest_time_than_lanes():
    """103 disks hold a horizon (always safe to take early) at the earliest time, more
    than the 2K = 32 entries a round selects: the sequential engine takes them in
    disk order.  A round keeps the first selected entries in disk order and drops
    the rest, so its lanes precede the dropped ties (a lane at t_drop may go; with
    t < t_drop required, no lane could, and the rounds spun forever, as in a channel
    of 65 536 disks with 118 wall contacts at t = 0)."""
    n = 1024
    one, rounds, a = _both_engines(n, 0.5)
    a = _tied_horizons(a)
    x, tx = one(a, n, 100 * n)
    y, ty = rounds(a, n, 100 * n)
    _assert_same_run(x, tx, y, ty)


def test_rounds_match_the_numpy_oracle():
    """From a melted state, 100 collisions in one chunk of rounds against the
    all-pairs NumPy oracle: every disk's collision count, the last pair, the
    elapsed time and all velocities (N = 400: 18 cells per side)."""
    scene = jd.Scene(400, 0.45, neighbours="cells", parallel_events=16)
    state = _melted(jd.Scene(400, 0.45, neighbours="cells"), 1000, seed=3)
    out, tally = jax.jit(jd.run_chunk(scene))(state, 100, 10_000)
    assert int(out.status) == Status.OK and int(tally.events) > 1.5 * int(tally.rounds)
    ref = reference_run(np.asarray(state.position), np.asarray(state.velocity),
                        scene.box_length, 100)
    counts = np.bincount(ref["pairs"].ravel(), minlength=scene.n_disks)
    np.testing.assert_array_equal(np.asarray(out.collision_count)
                                  - np.asarray(state.collision_count), counts)
    assert tuple(np.asarray(tally.last_pair)) == tuple(ref["pairs"][-1])
    assert float(tally.elapsed) == pytest.approx(ref["times"][-1], rel=1e-9)
    np.testing.assert_allclose(np.asarray(out.velocity), ref["vel"], atol=1e-9)


@pytest.mark.default_codegen
def test_rounds_stop_where_the_sequential_engine_stops():
    """The collisions asked for, an event budget that runs out (EVENT_BUDGET at the
    same event), and an overlap in the start (OVERLAP at the same event)."""
    sequential = jd.Scene(2048, 0.6, neighbours="cells")
    parallel = jd.Scene(2048, 0.6, neighbours="cells", parallel_events=32)
    one, rounds = jax.jit(jd.run_chunk(sequential)), jax.jit(jd.run_chunk(parallel))
    start = _melted(sequential, 0)
    for collisions, budget in ((37, 10_000), (500, 300)):
        a, ta = one(start, collisions, budget)
        b, tb = rounds(start, collisions, budget)
        _assert_same_run(a, ta, b, tb)
    assert int(b.status) == Status.EVENT_BUDGET and int(tb.events) == 300
    # two disks pushed into each other: both engines flag the same event
    pos = np.asarray(start.position).copy()
    partner = int(np.asarray(start.event_partner)[0])
    pos[partner] = pos[0] + np.array([0.5, 0.0])
    bad = jd.init_state(sequential, np.mod(pos, sequential.box_length),
                        np.asarray(start.velocity))
    a, ta = one(bad, 100, 10_000)
    b, tb = rounds(bad, 100, 10_000)
    assert int(a.status) == int(b.status) == Status.OVERLAP
    assert int(ta.events) == int(tb.events)


@pytest.mark.default_codegen
def test_batched_replicas_run_one_after_the_other():
    scene = jd.Scene(1024, 0.5, neighbours="cells", parallel_events=16)
    states, _ = jd.initial_ensemble(scene, 2, seed=4)
    out, tally = jax.jit(jax.vmap(jd.run_chunk(scene), in_axes=(0, None, None)))(
        states, 300, 30_000)
    one = jax.jit(jd.run_chunk(scene))
    for r in range(2):
        state = jax.tree_util.tree_map(lambda x: x[r], states)
        single, t1 = one(state, 300, 30_000)
        np.testing.assert_array_equal(np.asarray(out.position[r]), np.asarray(single.position))
        assert int(tally.collisions[r]) == int(t1.collisions) == 300


def test_simulate_runs_rounds_and_reports_them():
    result = jd.simulate(jd.Scene(1024, 0.5, neighbours="cells", parallel_events=16),
                         replicas=1, collisions_per_particle=2.0, equilibrate=0.0, seed=0,
                         progress=False)
    summary = result.summary()
    assert summary["status"] == {"ok": 1}
    assert summary["provenance"]["resolved"]["neighbours"] == "cells"
    assert summary["provenance"]["resolved"]["parallel_events"] == 16
    # Z against Henderson's equation of state (~1 % at nu = 0.5), within its sem
    z, theory = summary["pressure"], float(jd.theory.compressibility_factor(0.5))
    assert abs(z["mean"] - theory) <= 4.0 * z["sem"] + 0.02 * theory


def test_auto_takes_rounds_for_one_large_replica(monkeypatch):
    """parallel_events="auto" (the default) resolves to 32 lanes from ROUNDS_MIN_DISKS
    disks with cells (64 from ROUNDS_WIDE_MIN_DISKS), later in dilute gases (the
    threshold grows with lambda / ROUNDS_PATH), never without cells; one replica
    runs in rounds, a batch of two the batched layout, and an explicit K keeps a
    batch in rounds too."""
    from jaxdem import scene as scene_module
    assert jd.Scene(16384, 0.6).rounds_lanes == 32 == jd.Scene(16384, 0.15).rounds_lanes
    assert jd.Scene(4096, 0.6).rounds_lanes == 0
    assert jd.Scene(16384, 0.05).rounds_lanes == 0 and jd.Scene(65536, 0.05).rounds_lanes == 32
    assert jd.Scene(262144, 0.6).rounds_lanes == 64
    assert jd.Scene(16384, 0.6, neighbours="all-pairs").rounds_lanes == 0
    assert jd.Scene(16384, 0.6, parallel_events=0).rounds_lanes == 0
    # what a device holding R replicas runs: the batched layout for several with "auto"
    assert jd.Scene(16384, 0.6).lanes_for(1) == 32 and jd.Scene(16384, 0.6).lanes_for(4) == 0
    assert jd.Scene(4096, 0.6, neighbours="cells", parallel_events=16).lanes_for(4) == 16
    monkeypatch.setattr(scene_module, "ROUNDS_MIN_DISKS", 512)   # a small box takes them
    scene = jd.Scene(1024, 0.5, neighbours="cells")
    assert scene.rounds_lanes == 32
    states, _ = jd.initial_ensemble(scene, 2, seed=4)
    one = jax.tree_util.tree_map(lambda x: x[0], states)
    _, tally = jax.jit(jd.run_chunk(scene))(one, 50, 5000)
    assert int(tally.collisions) == 50 and int(tally.events) > 1.5 * int(tally.rounds)
    batch = jax.jit(jax.vmap(jd.run_chunk(scene), in_axes=(0, None, None)))
    _, tally = batch(states, 50, 5000)         # one event per loop iteration
    assert np.all(np.asarray(tally.collisions) == 50)
    np.testing.assert_array_equal(np.asarray(tally.rounds), np.asarray(tally.events))
    explicit = jd.Scene(1024, 0.5, neighbours="cells", parallel_events=32)
    _, tally = jax.jit(jax.vmap(jd.run_chunk(explicit), in_axes=(0, None, None)))(
        states, 50, 5000)
    assert np.all(np.asarray(tally.events) > 1.5 * np.asarray(tally.rounds))


def _leaves(tree):
    return {jax.tree_util.keystr(path): np.asarray(leaf)
            for path, leaf in jax.tree_util.tree_leaves_with_path(tree)}


#: Tally fields that are sums over events, which the rounds add in another order.
_SUMS = ("elapsed", "flight_length", "virial", "min_separation_sq")


@pytest.mark.default_codegen
@pytest.mark.parametrize("kw", [
    # (each case is a program of its own to compile, ~5 s: constant restitution rides
    # in the rough and tc-model cases, contact conduction in the channels' thermal
    # walls, where a channel's heat model allows it)
    dict(restitution=0.8, roughness=0.5),
    dict(restitution=0.9, tc=1e-3),
    dict(bifo=(0.5, 2.0), slices=4, stress=True, speed_bins=10),
    dict(bifo=(1.0,), nusselt=(2.0, 0.5), gradient_axis="both"),
], ids=["rough", "tc-model", "thermal-stress-speeds", "nusselt-gradient-both"])
def test_rounds_carry_granular_laws_and_every_observer_of_chunks(kw):
    """Granular laws and the observers with a carry of their own (dissipation,
    thermal channels, stress, speed bins): two chunks of rounds take the sequential
    engine's collisions bit for bit (every position, velocity, spin, entry, count
    and slot), and every observer's state and tally equals the sequential one's
    (the observers with a carry run once per committed event in the sequential
    order; the lanes' sums differ in the last bits, as the dynamics tests allow)."""
    n = 1024
    one, rounds, a = _both_engines(n, 0.5, **kw)
    b = a
    for _ in range(2):
        a, ta = one(a, 2 * n, 100 * n)
        b, tb = rounds(b, 2 * n, 100 * n)
        assert int(a.status) == int(b.status) == Status.OK
        assert int(tb.events) > 3 * int(tb.rounds)
        sa, sb = _leaves(a), _leaves(b)
        assert sa.keys() == sb.keys()
        for name in sa:
            if name.startswith((".thermal", ".kinetic_energy", ".rotational_energy")):
                np.testing.assert_allclose(sb[name], sa[name], rtol=1e-13, atol=1e-300,
                                           err_msg=name)
            else:
                np.testing.assert_array_equal(sb[name], sa[name], err_msg=name)
        la, lb = _leaves(ta._replace(rounds=None)), _leaves(tb._replace(rounds=None))
        assert la.keys() == lb.keys()
        for name in la:
            if name in ("." + f for f in ("collisions", "events", "flights", "last_pair")):
                np.testing.assert_array_equal(lb[name], la[name], err_msg=name)
            else:
                np.testing.assert_allclose(lb[name], la[name], rtol=1e-12, atol=1e-300,
                                           err_msg=name)
    if "slices" in kw:
        assert np.all(np.asarray(ta.thermal.slices) != 0)


def test_rounds_of_disks_of_their_own_sizes_take_the_same_collisions():
    """A binary mixture with restitution 0.9: the same collisions as the sequential
    engine (every disk's count, the last pair), positions and velocities within
    1e-12.  Not bit for bit: the two programs round the mass arithmetic of some
    collisions differently in the last bit (XLA fuses and contracts it per
    program), and the gas's chaos grows such an ulp by ~e per collision per disk, so
    the check is a short run of N/2 collisions from a melted state."""
    n = 1024
    one, rounds, start = _both_engines(n, 0.5, diameters="binary:1,1.4,0.5",
                                       restitution=0.9)
    a, ta = one(start, n // 2, 100 * n)
    b, tb = rounds(start, n // 2, 100 * n)
    assert int(a.status) == int(b.status) == Status.OK and int(tb.events) > 3 * int(tb.rounds)
    np.testing.assert_array_equal(np.asarray(b.collision_count), np.asarray(a.collision_count))
    np.testing.assert_array_equal(np.asarray(tb.last_pair), np.asarray(ta.last_pair))
    assert int(ta.events) == int(tb.events)
    for name in ("position", "velocity", "event_time"):
        np.testing.assert_allclose(np.asarray(getattr(b, name)), np.asarray(getattr(a, name)),
                                   rtol=0, atol=1e-12, err_msg=name)
    assert float(tb.energy_lost) == pytest.approx(float(ta.energy_lost), rel=1e-12)


@pytest.mark.default_codegen
def test_an_inelastic_collapse_ends_the_round_at_its_event():
    """Three disks on a line in a box of resting disks, e = 0.05 (they collapse,
    McNamara & Young 1992): the dissipation observer flags INELASTIC_COLLAPSE in
    the rounds at the same event as in the sequential engine, with the same state."""
    n, L = 256, 40.0
    nu = n * np.pi / (4 * L * L)
    kw = dict(restitution=0.05, neighbours="cells")
    sequential, parallel = jd.Scene(n, nu, **kw), jd.Scene(n, nu, parallel_events=8, **kw)
    side = np.arange(16) * 2.5 + 0.5               # a lattice of resting disks 2.5 apart
    pos = np.stack(np.meshgrid(side, side), -1).reshape(-1, 2).copy()
    pos[:3] = [[10.0, 21.75], [12.0, 21.75], [14.0, 21.75]]   # 1.25 from two rows
    vel = np.zeros((n, 2))
    vel[0], vel[2] = [1.0, 0.0], [-1.0, 0.0]
    # a gas below it (it reaches the line only after the collapse): its entries are
    # pending in every round, and must stay untaken after the flagged event
    below = pos[:, 1] < 15.0
    vel[below] = np.random.default_rng(7).normal(0.0, 1.0, (int(below.sum()), 2))
    state = jd.init_state(sequential, pos, vel)
    state = state._replace(kinetic_energy=jax.numpy.asarray(1.0, jax.numpy.float64))
    a, ta = jax.jit(jd.run_chunk(sequential))(state, 100_000, 1_000_000)
    b, tb = jax.jit(jd.run_chunk(parallel))(state, 100_000, 1_000_000)
    assert int(a.status) == int(b.status) == Status.INELASTIC_COLLAPSE
    assert int(ta.events) == int(tb.events) < 10_000
    for name in ("position", "velocity", "collision_count"):
        np.testing.assert_array_equal(np.asarray(getattr(b, name)), np.asarray(getattr(a, name)),
                                      err_msg=name)


@pytest.mark.parametrize("n,nu,gamma,e,chunk,wraps", [(2048, 0.3, 0.45, 0.9, 2048, 0),
                                                      (300, 0.1, 1.0, 0.8, 150, 3)],
                         ids=["dense", "dilute-wrapping"])
def test_rounds_under_shear_take_the_sequential_collisions(n, nu, gamma, e, chunk, wraps):
    """Lees-Edwards shear (the cells that move with the flow, stress and dissipation
    observed): over three chunks, rounds take the sequential engine's events (the
    same count, every disk's collision count, the last pair), the member table holds
    each disk once in its own slot, and positions, velocities and the stress agree
    to round-off.  Not bit for bit: XLA contracts the sliding images' multiply-adds
    into FMAs differently in the two programs (the first ulp apart at the 20th
    event of the dense box), and chaos grows it (1e-12 after 2N collisions there).
    Dilute, delta wraps the box several times, so the strips' labels move at clock
    resets in the rounds too (cells.roll_strips)."""
    kw = dict(shear_rate=gamma, restitution=e, stress=True, neighbours="cells")
    sequential = jd.Scene(n, nu, **kw)
    parallel = jd.Scene(n, nu, parallel_events=16, **kw)
    states, _ = jd.initial_ensemble(sequential, 1, seed=6)
    one, rounds = jax.jit(jd.run_chunk(sequential)), jax.jit(jd.run_chunk(parallel))
    a = b = jax.tree_util.tree_map(lambda x: x[0], states)
    slid, taken = 0.0, 0.0
    for _ in range(3):
        a, ta = one(a, chunk, 100_000)
        b, tb = rounds(b, chunk, 100_000)
        assert int(a.status) == int(b.status) == Status.OK
        assert int(ta.events) == int(tb.events)
        np.testing.assert_array_equal(np.asarray(b.collision_count),
                                      np.asarray(a.collision_count))
        np.testing.assert_array_equal(np.asarray(tb.last_pair), np.asarray(ta.last_pair))
        members, slot = np.asarray(b.cell_members), np.asarray(b.cell_slot)
        np.testing.assert_array_equal(members[slot], np.arange(n))
        assert np.sum(members < n) == n
        for name in ("position", "velocity", "image_offset"):
            np.testing.assert_allclose(np.asarray(getattr(b, name)), np.asarray(getattr(a, name)),
                                       rtol=0, atol=1e-8, err_msg=name)
        np.testing.assert_allclose(np.asarray(tb.stress_collisional),
                                   np.asarray(ta.stress_collisional), rtol=1e-8)
        slid += float(tb.elapsed) * float(b.shear_speed) / float(b.box_length)
        taken += int(tb.events) / int(tb.rounds) / 3
    assert slid >= wraps
    assert taken > (5.0 if n > 1000 else 1.5)


@pytest.mark.default_codegen
@pytest.mark.parametrize("n,kw", [
    (1024, dict(diffusion=True, diffusion_lags=21, diffusion_origins=4)),
    (200, dict(diffusion=True, diffusion_lags=21, diffusion_origins=4)),
    (1024, dict(bifo=(1.0,), profiles=8, stress=True)),
    (1024, dict(transport=True)),
], ids=["diffusion", "diffusion-small", "thermal-profiles", "transport"])
def test_rounds_in_sample_intervals_take_the_sequential_events(n, kw):
    """Sampled chunks (diffusion's correlator, thermal and solid-fraction profiles,
    the Green-Kubo/Helfand moments): three calls of five sample intervals each, the
    events before each sample time in rounds (none past it), every disk advanced to
    the sample exactly, the observers' samples.  Every position, velocity, entry,
    count, slot and observer state equals the sequential engine's bit for bit (the
    transport moments to 1e-13: FMAs), and so does every tally but the lanes' sums.
    N = 200 resets the clock every SAMPLED_BLOCK events, N = 1024 every N/16 (both
    as the engine does)."""
    sequential = jd.Scene(n, 0.4, neighbours="cells", **kw)
    parallel = jd.Scene(n, 0.4, neighbours="cells", parallel_events=16, **kw)
    states, _ = jd.initial_ensemble(sequential, 1, seed=2)
    one, rounds = jax.jit(jd.run_sampled(sequential)), jax.jit(jd.run_sampled(parallel))
    a = b = jax.tree_util.tree_map(lambda x: x[0], states)
    for _ in range(3):
        a, ta = one(a, 5, 100_000)
        b, tb = rounds(b, 5, 100_000)
        assert int(a.status) == int(b.status) == Status.OK
        assert int(tb.events) > 1.5 * int(tb.rounds)
        sa, sb = _leaves(a), _leaves(b)
        for name in sa:
            if name.startswith(".transport"):
                np.testing.assert_allclose(sb[name], sa[name], rtol=1e-13, atol=1e-300,
                                           err_msg=name)
            else:
                np.testing.assert_array_equal(sb[name], sa[name], err_msg=name)
        la, lb = _leaves(ta._replace(rounds=None)), _leaves(tb._replace(rounds=None))
        for name in la:
            if name[1:] in _SUMS or name.startswith(".transport"):
                np.testing.assert_allclose(lb[name], la[name], rtol=1e-12, err_msg=name)
            else:
                np.testing.assert_array_equal(lb[name], la[name], err_msg=name)


@pytest.mark.default_codegen
@pytest.mark.parametrize("kw,exact", [
    (dict(walls="flat", gravity=0.2), True),
    (dict(walls="bumpy", gravity=0.05, restitution=0.9), True),
    (dict(walls="moving:1.0", restitution=0.9, stress=True), True),
    (dict(walls="flat", wall_temperatures=(0.0, 1.0), bifo=(1.0,),
          contact_conductance=(0.5, 1.0)), True),
    (dict(walls="vibrated:0.5:0.1", gravity=0.05, restitution=0.9,
          restitution_threshold=0.02), False),
], ids=["flat-gravity", "bumps-gravity", "couette", "thermal-walls", "vibrated-floor"])
def test_rounds_in_channels_take_the_sequential_collisions(kw, exact):
    """Channels between walls (flat walls under gravity, bumps under gravity with
    their quartic contacts, sliding walls, thermal walls with contact conduction
    between the disks, a vibrating floor): wall
    contacts are lanes of their own (one disk, its own partner), and two chunks of
    rounds take the sequential engine's events: the same event count, every disk's
    collision count, the wall tallies.  Bit for bit but for the thermal walls'
    exchange and the energy the walls take (1e-13, FMAs) and the vibrating floor,
    whose sin/cos arithmetic rounds otherwise in the two programs (positions
    1e-13 apart after 4N collisions; the test runs 2N)."""
    n = 1024
    one, rounds, a = _both_engines(n, 0.3, **kw)
    b = a
    for _ in range(2):
        a, ta = one(a, n, 100 * n)
        b, tb = rounds(b, n, 100 * n)
        assert int(a.status) == int(b.status) == Status.OK
        assert int(ta.events) == int(tb.events) > 3 * int(tb.rounds)
        np.testing.assert_array_equal(np.asarray(b.collision_count),
                                      np.asarray(a.collision_count))
        np.testing.assert_allclose(np.asarray(tb.walls), np.asarray(ta.walls), rtol=1e-12)
        sa, sb = _leaves(a), _leaves(b)
        for name in sa:
            sums = name.startswith((".thermal", ".kinetic_energy", ".rotational_energy"))
            if exact and not sums:
                np.testing.assert_array_equal(sb[name], sa[name], err_msg=name)
            elif name.startswith((".position", ".velocity")) or sums:
                np.testing.assert_allclose(sb[name], sa[name], rtol=1e-13,
                                           atol=1e-10 if not exact else 1e-12, err_msg=name)
    assert np.asarray(tb.walls)[:2].sum() > 5              # wall contacts were taken


def test_simulate_runs_a_cooling_gas_in_rounds():
    """The homogeneous cooling state through ``simulate`` (the driver's time series
    per chunk): rounds give the sequential engine's psi(tau) and a2(tau)."""
    kw = dict(restitution=0.9, cooling=True, neighbours="cells")
    out = [jd.simulate(jd.Scene(1024, 0.4, parallel_events=k, **kw), replicas=1,
                       collisions_per_particle=3.0, equilibrate=0.0, seed=3,
                       progress=False).summary()["cooling"] for k in (0, 16)]
    assert out[0]["tau"] == out[1]["tau"]
    for name in ("psi", "a2", "collision_rate"):
        np.testing.assert_allclose(out[1][name], out[0][name], rtol=1e-12, err_msg=name)
    assert out[1]["psi"][-1] < 0.8 * out[1]["psi"][0]      # it did cool (Haff: 0.75)


@pytest.mark.parametrize("kw,match", [
    (dict(parallel_events=1), r"parallel_events must be 'auto', 0 or in \[2, 1024\], got 1"),
    (dict(parallel_events="fast"), r"parallel_events must be 'auto', 0 or in \[2, 1024\]"),
    (dict(parallel_events=-3), "parallel_events must be an integer >= 0"),
    (dict(parallel_events=2.5), "parallel_events must be an integer >= 0"),
    (dict(parallel_events=8, neighbours="all-pairs"), "parallel_events needs a cell grid"),
])
def test_bad_parallel_events_are_refused_before_compiling(kw, match):
    with pytest.raises(ValueError, match=match):
        jd.Scene(1024, 0.5, **kw)


def test_cli_parallel_events(tmp_path):
    import json

    from jaxdem.cli import main

    rc = main(["simulate", "--n", "1024", "--nu", "0.5", "--neighbours", "cells",
               "--parallel-events", "16", "--replicas", "1", "--collisions", "1",
               "--equilibrate", "0", "--out", str(tmp_path)])
    assert rc == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["provenance"]["arguments"]["parallel_events"] == 16
    assert summary["status"] == {"ok": 1}


def test_bench_reports_events_per_round(capsys):
    import json

    from jaxdem.cli import main

    rc = main(["bench", "--n", "1024", "--nu", "0.5", "--neighbours", "cells",
               "--parallel-events", "16", "--replicas", "1", "--collisions", "1",
               "--no-reference", "--json"])
    row = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert rc == 0 and row["parallel_events"] == 16 and row["events_per_round"] > 1.5


def test_bench_reports_the_lanes_a_device_ran(capsys, monkeypatch):
    """With "auto" (bench's default, as simulate's) a batch of two replicas on a
    device runs the batched layout though one replica would run in rounds: the row
    says so (0 lanes, one event per loop iteration; it said 32 lanes)."""
    import json

    from jaxdem import scene as scene_module
    from jaxdem.cli import main

    monkeypatch.setattr(scene_module, "ROUNDS_MIN_DISKS", 512)   # a small box takes them
    rc = main(["bench", "--n", "1024", "--nu", "0.5", "--neighbours", "cells",
               "--replicas", "2", "--devices", "1", "--collisions", "1",
               "--no-reference", "--json"])
    row = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert rc == 0 and row["parallel_events"] == 0 and row["events_per_round"] == 1.0
    assert jd.Scene(1024, 0.5, neighbours="cells").lanes_for(1) == 32   # one would round
    with pytest.raises(SystemExit):
        main(["bench", "--parallel-events", "fast"])
    assert "parallel-events must be 'auto' or a whole number" in capsys.readouterr().err


@pytest.mark.default_codegen
def test_rounds_that_commit_nothing_flag_the_replica(monkeypatch):
    """The guard against a hang: the tie rule put back as it was (t < t_drop), so the
    103 tied horizons leave no lane that may go.  The rounds, which spun forever
    then, now stop after STALL_ROUNDS rounds that committed nothing and flag the
    replica NO_PROGRESS, its state as it was (no event taken).  (Last in the module:
    the caches it clears would make the later tests compile again what they share.)"""
    from jaxdem import rounds as rounds_module
    n = 1024
    sequential = jd.Scene(n, 0.5, neighbours="cells")
    states, _ = jd.initial_ensemble(sequential, 1, seed=2)
    a = jax.tree_util.tree_map(lambda x: x[0], states)
    a = _tied_horizons(a)
    monkeypatch.setattr(rounds_module, "_may_go", lambda t, t_drop: t < t_drop)
    jax.clear_caches()       # trace the patched rule (K = 12: a program of its own)
    try:
        out, tally = jax.jit(jd.run_chunk(jd.Scene(n, 0.5, neighbours="cells",
                                                   parallel_events=12)))(a, n, 100 * n)
    finally:
        jax.clear_caches()   # nothing traced with the patched rule outlives the test
    assert int(out.status) == Status.NO_PROGRESS
    assert Status.NAMES[Status.NO_PROGRESS] == "no_progress"
    assert int(tally.events) == 0 and int(tally.rounds) == rounds_module.STALL_ROUNDS
    np.testing.assert_array_equal(np.asarray(out.position), np.asarray(a.position))
