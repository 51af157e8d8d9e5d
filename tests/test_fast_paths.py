"""The batched (N, R)-layout chunk against JAX's generic batching of the one-replica loop.

``jax.vmap(run_chunk(scene))`` dispatches to :func:`jaxdem.run_chunk_batched`
(``custom_vmap``): the event loop run on (field, N, R) arrays through
:data:`jaxdem.layout.BATCHED`.  The reference is ``jax.vmap`` of the same loop on
one replica's arrays without that dispatch (``run_chunk(scene, fast_batching=False)``),
which JAX batches with its own rules.  Both run the same physics code, so these
tests check the data movement of the batched layout (gathers, scatters, tiles,
padding, idle masking): they must take the same events in the same order.  The
physics of both layouts is checked against the NumPy oracle in tests/test_engine.py.  Chaos amplifies round-off over a few dozen
collisions, so the strict comparisons advance both paths one collision at a
time from the *reference's* state (as the oracle test does), and compare every
field of the chunk tally and the state; longer runs compare whole chunks where
the dynamics stay close (dense boxes, short chunks).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import Status
from jaxdem import initial_ensemble


def _paths(scene):
    ref = jax.jit(jax.vmap(jd.run_chunk(scene, fast_batching=False), in_axes=(0, None, None)))
    fast = jax.jit(jd.run_chunk_batched(scene))
    return ref, fast


def _close(a, b, rtol, atol=0.0, what=""):
    np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64),
                               rtol=rtol, atol=atol, err_msg=what)


#: (relative tolerance of times and sums, absolute tolerance of velocities, positions
#: in units of L, thermal state) per dtype; measured worst cases over these tests are
#: ~5e-13 / 3e-14 (float64) and ~8e-5 / 2e-6 (float32).
TOLERANCES = {"float64": (1e-9, 1e-11, 1e-11, 1e-11), "float32": (2e-3, 2e-5, 2e-5, 2e-5)}


def _compare_step(scene, ref_out, fast_out, tol=None):
    (ra, ta), (fa, tb) = ref_out, fast_out
    tol, vtol, xtol, ttol = TOLERANCES[scene.dtype] if tol is None else (tol,) * 4
    np.testing.assert_array_equal(np.asarray(ta.last_pair), np.asarray(tb.last_pair))
    for name in ("collisions", "events", "flights"):
        np.testing.assert_array_equal(np.asarray(getattr(ta, name)), np.asarray(getattr(tb, name)),
                                      err_msg=name)
    np.testing.assert_array_equal(np.asarray(ra.status), np.asarray(fa.status))
    np.testing.assert_array_equal(np.asarray(ra.collision_count), np.asarray(fa.collision_count))
    _close(ta.elapsed, tb.elapsed, tol, 1e-300, "elapsed")
    _close(ta.virial, tb.virial, tol, tol, "virial")
    _close(ta.flight_length, tb.flight_length, tol, tol, "flight_length")
    _close(ta.min_separation_sq, tb.min_separation_sq, tol, 0, "min_separation_sq")
    _close(ra.velocity, fa.velocity, 0, vtol, "velocity")
    # positions: compare through the periodic box
    L = np.asarray(ra.box_length)[:, None, None]
    d = np.asarray(ra.position, np.float64) - np.asarray(fa.position, np.float64)
    d -= L * np.round(d / L)
    assert np.max(np.abs(d)) < xtol * np.max(L)
    if scene.thermal:
        _close(ta.thermal.flux, tb.thermal.flux, tol, ttol, "flux")
        if scene.slices:
            _close(ta.thermal.slices, tb.thermal.slices, tol, ttol, "slices")
        _close(ra.thermal.deviation, fa.thermal.deviation, tol, ttol, "deviation")


SCENES = [
    jd.Scene(64, 0.6),                   # auto: one horizon per row
    jd.Scene(64, 0.6, horizons="pair"),
    jd.Scene(86, 0.68),                  # Hunt's densest cell
    jd.Scene(50, 0.015),                 # most dilute cell: many horizon events
    jd.Scene(50, 0.015, horizons="row"),
    jd.Scene(24, 0.35),
    jd.Scene(3, 0.05),                   # periodic images of the same partner
    jd.Scene(2, 0.2),
    jd.Scene(3, 0.05, horizons="row"),
    # (not N = 2 with row horizons: both disks then have the same horizon by
    # symmetry, an exact tie that the two layouts may break in either order; its
    # collisions are checked against the oracle in tests/test_engine.py)
    jd.Scene(24, 0.3, bifo=(0.1, 3.0), sigma=(0.0, math.inf), slices=3),
    jd.Scene(24, 0.3, bifo=(0.1,), slices=2, horizons="row"),
    # rows with no contact at all (p == k): the batched loop closes one flight
    jd.Scene(3, 0.05, bifo=(1.0, 0.01), slices=2, horizons="row"),
    jd.Scene(64, 0.4, dtype="float32"),
    jd.Scene(64, 0.4, dtype="float32", horizons="pair"),
    jd.Scene(24, 0.3, bifo=(0.5,), dtype="float32"),
]


@pytest.mark.parametrize("scene", SCENES, ids=[
    f"N{s.n_disks}-nu{s.solid_fraction}-{s.dtype}" + ("-thermal" if s.thermal else "")
    + ("-row" if s.row_horizons else "-pair") for s in SCENES])
def test_same_events_collision_by_collision(scene):
    state, _ = initial_ensemble(scene, 5, seed=4)
    ref, fast = _paths(scene)
    for _ in range(25):
        ref_out = ref(state, 1, 10_000)
        fast_out = fast(state, 1, 10_000)
        _compare_step(scene, ref_out, fast_out)
        state = ref_out[0]


def test_same_collision_sequence_over_whole_chunks_and_tiles():
    """600 replicas (three tiles of 200 at N = 64) over chunks of 40 collisions in a
    dense box, where round-off grows slowly: same pairs, same event counts."""
    scene = jd.Scene(64, 0.6)
    assert jd.layout.tile_shape(600, 64) == (3, 200)
    state, _ = initial_ensemble(scene, 600, seed=1)
    ref, fast = _paths(scene)
    for _ in range(3):
        ref_out = ref(state, 40, 100_000)
        fast_out = fast(state, 40, 100_000)
        _compare_step(scene, ref_out, fast_out, 1e-8)
        state = ref_out[0]


def test_vmap_dispatches_to_the_batched_path():
    """vmap of run_chunk is the batched (5, N, R) loop for every scene: dynamics,
    thermal channels, diffusion (images carried) and speed bins."""
    def field_shapes(scene):
        state, _ = initial_ensemble(scene, 3, seed=0)
        jaxpr = jax.make_jaxpr(jax.vmap(jd.run_chunk(scene), in_axes=(0, None, None)))(
            state, 2, 100)
        return (5, scene.n_disks, 3) in {tuple(v.aval.shape) for eqn in _eqns(jaxpr.jaxpr)
                                          for v in eqn.outvars if hasattr(v.aval, "shape")}
    assert field_shapes(jd.Scene(13, 0.2))
    assert field_shapes(jd.Scene(13, 0.2, bifo=(1.0,)))
    assert field_shapes(jd.Scene(13, 0.2, diffusion=True, diffusion_lags=7))
    assert field_shapes(jd.Scene(13, 0.2, speed_bins=4))
    scene = jd.Scene(13, 0.2, diffusion=True, diffusion_lags=7, diffusion_origins=3)
    state, _ = initial_ensemble(scene, 3, seed=0)
    jaxpr = jax.make_jaxpr(jax.vmap(jd.run_sampled(scene), in_axes=(0, None, None)))(
        state, 2, 100)
    shapes = {tuple(v.aval.shape) for eqn in _eqns(jaxpr.jaxpr) for v in eqn.outvars
              if hasattr(v.aval, "shape")}
    assert (5, 13, 3) in shapes and (3, 2, 13, 3) in shapes    # F and the origin buffer


def _eqns(jaxpr):
    for eqn in jaxpr.eqns:
        yield eqn
        for param in eqn.params.values():
            for sub in (param if isinstance(param, (tuple, list)) else (param,)):
                if hasattr(sub, "jaxpr") and hasattr(sub.jaxpr, "eqns"):
                    yield from _eqns(sub.jaxpr)
                elif hasattr(sub, "eqns"):
                    yield from _eqns(sub)


def test_vmap_and_explicit_batched_call_agree_and_per_replica_limits():
    scene = jd.Scene(20, 0.3)
    state, _ = initial_ensemble(scene, 4, seed=2)
    via_vmap = jax.jit(jax.vmap(jd.run_chunk(scene), in_axes=(0, None, None)))(state, 30, 5000)
    direct = jax.jit(jd.run_chunk_batched(scene))(state, 30, 5000)
    for x, y in zip(jax.tree_util.tree_leaves(via_vmap), jax.tree_util.tree_leaves(direct)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # per-replica collision limits (batched n_collisions) are honoured
    limits = jnp.array([1, 5, 0, 17], jnp.int32)
    out, tally = jax.jit(jax.vmap(jd.run_chunk(scene), in_axes=(0, 0, None)))(state, limits, 5000)
    np.testing.assert_array_equal(np.asarray(tally.collisions), np.asarray(limits))
    assert np.all(np.asarray(out.status) == Status.OK)


def test_statuses_in_the_batched_path():
    scene = jd.Scene(16, 0.2)
    state, _ = initial_ensemble(scene, 4, seed=0)
    pos = np.asarray(state.position).copy()
    pos[1, 1] = pos[1, 0] + np.array([0.5, 0.0])          # replica 1 overlaps
    vel = np.asarray(state.velocity).copy()
    vel[2] = 0.0                                           # replica 2 at rest
    bad = jax.vmap(jd.predict_all)(jnp.asarray(pos), jnp.asarray(vel), state.box_length,
        state.overlap_tol_sq)
    bad = bad._replace(status=bad.status.at[3].set(Status.PADDING))   # replica 3: filler
    _, fast = _paths(scene)
    out, tally = fast(bad, 50, 5000)
    assert list(np.asarray(out.status)) == [Status.OK, Status.OVERLAP, Status.NO_EVENT,
                                            Status.PADDING]
    assert int(tally.collisions[3]) == 0 and int(tally.events[3]) == 0
    np.testing.assert_array_equal(np.asarray(out.position[3]), np.asarray(bad.position[3]))
    # an event budget too small for the collisions asked for
    out, tally = fast(state, 1000, 10)
    assert np.all(np.asarray(out.status) == Status.EVENT_BUDGET)
    assert np.all(np.asarray(tally.events) == 10)


def test_three_disks_at_one_instant_and_periodic_boundary_batched():
    """The symmetric edge cases of test_engine, through the batched path (R = 1)."""
    L = 20.0
    scene = jd.Scene(3, 3 * math.pi / (4 * L**2))
    pos = np.array([[5.0, 10.0], [10.0, 10.0], [15.0, 10.0]])
    vel = np.array([[1.0, 0.0], [0.0, 0.0], [-1.0, 0.0]])
    one = jd.init_state(scene, pos, vel)
    batch = jax.tree_util.tree_map(lambda x: x[None], one)
    _, fast = _paths(scene)
    out, tally = fast(batch, 2, 100)
    assert int(tally.collisions[0]) == 2
    assert float(tally.elapsed[0]) == pytest.approx(4.0, abs=1e-12)
    v = np.asarray(out.velocity[0])
    np.testing.assert_allclose(v.sum(axis=0), 0.0, atol=1e-15)
    L = 10.0
    scene = jd.Scene(2, 2 * math.pi / (4 * L**2))
    one = jd.init_state(scene, np.array([[0.0, 5.0], [L - 3.0, 5.0]]),
                        np.array([[-1.0, 0.0], [1.0, 0.0]]))
    _, fast = _paths(scene)
    _, tally = fast(jax.tree_util.tree_map(lambda x: x[None], one), 1, 100)
    assert float(tally.elapsed[0]) == pytest.approx(1.0, rel=1e-12)


def test_long_run_conserves_and_keeps_positions_in_the_box():
    """Many clock resets: energy and momentum to round-off, positions wrapped, float32 too."""
    for dtype, drift, sep in (("float64", 1e-12, 1e-9), ("float32", 1e-4, 2e-3)):
        scene = jd.Scene(64, 0.5, dtype=dtype)
        state, _ = initial_ensemble(scene, 8, seed=3)
        e0 = np.sum(np.asarray(state.velocity, np.float64) ** 2, axis=(1, 2))
        out, tally = jax.jit(jd.run_chunk_batched(scene))(state, 20_000, 10**7)
        assert np.all(np.asarray(out.status) == Status.OK)
        e1 = np.sum(np.asarray(out.velocity, np.float64) ** 2, axis=(1, 2))
        assert np.max(np.abs(e1 / e0 - 1)) < drift
        assert np.max(np.abs(np.asarray(out.velocity, np.float64).sum(axis=1))) < 1e3 * drift
        pos = np.asarray(out.position)
        assert pos.min() >= 0.0 and pos.max() <= scene.box_length
        assert np.sqrt(np.min(np.asarray(tally.min_separation_sq))) > 1 - sep


@pytest.mark.parametrize("n,nu", [(86, 0.68), (50, 0.015), (3, 0.05)])
def test_batched_path_matches_numpy_oracle(n, nu):
    """The batched path (3 replicas) against the independent NumPy oracle, collision
    by collision from its own state, as tests/test_engine.py does for one replica."""
    from jaxdem.reference import reference_run
    scene = jd.Scene(n, nu)
    state, _ = initial_ensemble(scene, 3, seed=1)
    fast = jax.jit(jd.run_chunk_batched(scene))
    for _ in range(60):
        after, tally = fast(state, 1, 10_000)
        for r in range(3):
            ref = reference_run(np.asarray(state.position[r]), np.asarray(state.velocity[r]),
                                scene.box_length, 1)
            assert tuple(np.asarray(tally.last_pair[r])) == tuple(ref["pairs"][0])
            assert float(tally.elapsed[r]) == pytest.approx(ref["times"][0], rel=1e-9, abs=1e-12)
            np.testing.assert_allclose(np.asarray(after.velocity[r]), ref["vel"], atol=1e-9)
        assert np.all(np.asarray(after.status) == Status.OK)
        state = after


SAMPLED_SCENES = [
    jd.Scene(24, 0.3, diffusion=True, diffusion_lags=17, diffusion_origins=4),
    jd.Scene(24, 0.3, diffusion=True, diffusion_lags=17, diffusion_origins=4, speed_bins=5,
             bifo=(1.0,), slices=2),
    jd.Scene(50, 0.015, diffusion=True, diffusion_lags=9, diffusion_origins=3),   # dilute
    jd.Scene(3, 0.05, diffusion=True, diffusion_lags=9, diffusion_origins=9),     # images
    jd.Scene(64, 0.4, diffusion=True, diffusion_lags=17, diffusion_origins=4, dtype="float32"),
    jd.Scene(64, 0.6, diffusion=True, diffusion_lags=17, diffusion_origins=4, speed_bins=4,
             horizons="row"),
]


def _compare_trees(a, b, tol, what):
    """Every leaf of two (state, tally) outputs: integers equal, floats to ``tol``
    relative to the leaf's largest magnitude (positions through the box)."""
    for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(a)[0],
                            jax.tree_util.tree_leaves(b)):
        name = what + jax.tree_util.keystr(path)
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind in "iub":
            np.testing.assert_array_equal(x, y, err_msg=name)
            continue
        x, y = x.astype(np.float64), y.astype(np.float64)
        finite = np.isfinite(x)
        np.testing.assert_array_equal(finite, np.isfinite(y), err_msg=name)
        scale = max(1.0, float(np.max(np.abs(x[finite]), initial=0.0)))
        diff = np.abs(x[finite] - y[finite])
        if ".position" in name:
            diff = np.minimum(diff, np.abs(diff - np.asarray(a[0].box_length).max()))
        assert float(np.max(diff, initial=0.0)) <= tol * scale, name


@pytest.mark.parametrize("scene", SAMPLED_SCENES, ids=[
    f"N{s.n_disks}-nu{s.solid_fraction}-{s.dtype}" + ("-bins" if s.speed_bins else "")
    + ("-row" if s.row_horizons else "-pair") for s in SAMPLED_SCENES])
def test_sampled_batched_path_matches_vmapped_reference(scene):
    """The batched sampled loop (samples at each replica's own times, correlator
    in the (O, 2, N, R) layout, images, speed bins, thermal channels) against
    ``vmap`` of the single-replica sampled loop: same events, same sample sums,
    sample by sample from the reference's state (chaos amplifies round-off)."""
    tol = 1e-9 if scene.dtype == "float64" else 3e-4
    state, _ = initial_ensemble(scene, 5, seed=4)
    ref = jax.jit(jax.vmap(jd.run_sampled(scene, fast_batching=False), in_axes=(0, None, None)))
    fast = jax.jit(jax.vmap(jd.run_sampled(scene), in_axes=(0, None, None)))
    for step in range(6):
        a, b = ref(state, 3, 10_000), fast(state, 3, 10_000)
        _compare_trees(a, b, tol, f"step {step}: ")
        state = a[0]
    assert np.all(np.asarray(state.status) == Status.OK)
    assert int(np.asarray(state.diffusion.sample).min()) == 18


@pytest.mark.parametrize("n,kw", [
    (512, dict(diffusion=True, diffusion_lags=17, diffusion_origins=4)),
    (512, dict(bifo=(1.0,), profiles=8)),
    (1024, dict(diffusion=True, diffusion_lags=17, diffusion_origins=4))],
    ids=["diffusion", "profiles", "diffusion-batched-large"])
def test_one_large_sampled_replica_matches_the_batched_layout(n, kw):
    """Large boxes in sample intervals (with the blocked queue: one replica from
    LARGE_SAMPLED_MIN_DISKS, a tile of replicas from BATCHED_BLOCKED_MIN_DISKS) reset
    their clock every N/16 events and end each block at the sample time (not every
    SAMPLED_BLOCK events, idling): one replica takes the same events, samples and
    sums as the same replica in a batch of two, to round-off (the clock resets fall
    elsewhere), sample by sample from the batched state.  N = 512: the batch keeps
    SAMPLED_BLOCK; N = 1024: both the new blocks."""
    scene = jd.Scene(n, 0.3, neighbours="cells", **kw)
    state, _ = initial_ensemble(scene, 2, seed=3)
    batched = jax.jit(jax.vmap(jd.run_sampled(scene), in_axes=(0, None, None)))
    one = jax.jit(jd.run_sampled(scene))
    first = lambda tree: jax.tree_util.tree_map(lambda x: x[0], tree)
    # the member tables may bin a disk at a cell's edge apart (positions an ulp
    # apart): each must hold every disk once, in the slot it holds
    binned = lambda out: (out[0]._replace(cell_members=None, cell_slot=None), out[1])
    for step in range(3):
        a = first(batched(state, 12, 100_000))
        b = one(first(state), 12, 100_000)
        _compare_trees(binned(a), binned(b), 1e-9, f"step {step}: ")
        for out in (a[0], b[0]):
            members, slot = np.asarray(out.cell_members), np.asarray(out.cell_slot)
            np.testing.assert_array_equal(members[slot], np.arange(n))
        assert int(b[1].events) > n // 16         # clock resets inside the intervals
        state = batched(state, 12, 100_000)[0]
    assert int(np.asarray(state.status)[0]) == Status.OK


def test_speed_bins_batched_path_matches_vmapped_reference():
    scene = jd.Scene(24, 0.3, speed_bins=6)
    state, _ = initial_ensemble(scene, 5, seed=2)
    ref, fast = _paths(scene)
    for step in range(4):
        a, b = ref(state, 10, 10_000), fast(state, 10, 10_000)
        _compare_trees(a, b, 1e-9, f"step {step}: ")
        state = a[0]
    assert int(np.asarray(a[1].speed_bins.flights).sum()) > 0


def test_sampled_batched_statuses_and_budget():
    """A replica flagged inside a sample interval keeps its correlator untouched;
    a per-sample event budget too small flags EVENT_BUDGET and stops sampling."""
    scene = jd.Scene(16, 0.2, diffusion=True, diffusion_lags=5, diffusion_origins=5)
    state, _ = initial_ensemble(scene, 3, seed=0)
    pos = np.asarray(state.position).copy()
    pos[1, 1] = pos[1, 0] + np.array([0.5, 0.0])          # replica 1 overlaps
    bad = jax.vmap(jd.predict_all)(jnp.asarray(pos), state.velocity, state.box_length,
        state.overlap_tol_sq)
    bad = bad._replace(diffusion=state.diffusion, speed_bin_width=None)
    fast = jax.jit(jax.vmap(jd.run_sampled(scene), in_axes=(0, None, None)))
    out, tally = fast(bad, 4, 10_000)
    assert list(np.asarray(out.status)) == [Status.OK, Status.OVERLAP, Status.OK]
    assert list(np.asarray(out.diffusion.sample)) == [4, 0, 4]
    assert int(np.asarray(tally.diffusion.pairs)[1].sum()) == 0
    ref = jax.jit(jax.vmap(jd.run_sampled(scene, fast_batching=False), in_axes=(0, None, None)))
    out, tally = fast(state, 4, 1)                 # one event per sample interval
    status = np.asarray(out.status)
    assert np.any(status == Status.EVENT_BUDGET)
    samples = np.asarray(out.diffusion.sample)
    assert np.all(samples[status == Status.EVENT_BUDGET] < 4)
    _compare_trees(ref(state, 4, 1), (out, tally), 1e-9, "budget: ")


@pytest.mark.parametrize("horizons", ["pair", "row"])
def test_a_nan_replica_is_flagged_not_averaged(horizons):
    """A replica whose state holds a NaN is flagged NON_FINITE by both paths and
    both horizon kinds, at its first event that meets the NaN or at the end of the
    chunk at the latest; the others run on untouched."""
    scene = jd.Scene(16, 0.5, horizons=horizons)
    state, _ = initial_ensemble(scene, 3, seed=0)
    vel = np.asarray(state.velocity).copy()
    vel[1, 3, 0] = np.nan
    bad = jax.vmap(jd.predict_all)(state.position, jnp.asarray(vel), state.box_length,
        state.overlap_tol_sq)
    ref, fast = _paths(scene)
    for fn in (ref, fast):
        out, tally = fn(bad, 40, 5000)
        assert list(np.asarray(out.status)) == [Status.OK, Status.NON_FINITE, Status.OK]
        assert list(np.asarray(tally.collisions)[[0, 2]]) == [40, 40]
    # the same in a sampled (diffusion) chunk
    scene = jd.Scene(16, 0.5, horizons=horizons, diffusion=True, diffusion_lags=5,
                     diffusion_origins=5)
    state, _ = initial_ensemble(scene, 3, seed=0)
    bad = bad._replace(diffusion=state.diffusion)
    for fn in (jd.run_sampled(scene, fast_batching=False), jd.run_sampled(scene)):
        out, tally = jax.jit(jax.vmap(fn, in_axes=(0, None, None)))(bad, 4, 10_000)
        assert list(np.asarray(out.status)) == [Status.OK, Status.NON_FINITE, Status.OK]
        samples = np.asarray(out.diffusion.sample)
        assert samples[0] == samples[2] == 4


@pytest.mark.parametrize("horizons", ["pair", "row"])
def test_overlap_tolerance_in_the_state_decides_the_flag(horizons):
    """The tolerance travels in the state: a pair 0.8 d apart is an overlap with
    a tolerance of 0.1 d and not with 0.3 d, in both paths, from one compilation."""
    flags = {}
    for tol in (0.1, 0.3):
        scene = jd.Scene(16, 0.2, horizons=horizons, overlap_tolerance=tol)
        state, _ = initial_ensemble(scene, 2, seed=0)
        assert np.allclose(np.asarray(state.overlap_tol_sq), (1.0 - tol) ** 2)
        pos = np.asarray(state.position).copy()
        pos[1, 1] = pos[1, 0] + np.array([0.8, 0.0])          # replica 1: 0.8 d apart
        bad = jax.vmap(jd.predict_all)(jnp.asarray(pos), state.velocity,
                                            state.box_length, state.overlap_tol_sq)
        ref, fast = _paths(scene)
        flags[tol] = [list(np.asarray(fn(bad, 20, 5000)[0].status)) for fn in (ref, fast)]
    assert flags[0.1] == [[Status.OK, Status.OVERLAP]] * 2
    assert flags[0.3] == [[Status.OK, Status.OK]] * 2
