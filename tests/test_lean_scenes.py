"""Lean scenes: a scene carries and compiles only the optional parts it switches on,
and changing numbers that do not change shapes never recompiles.

How it is checked
-----------------
* State / tally pytrees: the optional sub-states (``thermal``, ``diffusion``,
  ``speed_bin_width``; ``ThermalTally.slices``, ``diffusion``, ``speed_bins``) are
  ``None`` unless switched on, and an optional part switched on alone adds exactly
  its own leaves.
* Jaxpr: the traced ``run_chunk`` / ``run_sampled`` of one replica is walked
  recursively (inside ``while``/``scan``/``jit``) collecting every array shape
  and primitive.  The optional sizes are chosen distinct from each other and
  from the loop's own packing sizes (its per-disk field rows and per-replica
  accumulator rows: :data:`LOOP_DIMS`): N = 13 disks, C = 7 channels, O = 9
  origins, G = 11 lags, B = 17 speed bins, so a shape with 7, 9, 11 or 17 in
  it can only come from that part; ``exp``/``expm1`` are
  the thermal relaxation, ``ceil`` the slice-crossing count, ``rem`` the
  origin ring buffer of the correlator.
* Recompilation: ``jax.monitoring`` duration events are recorded while
  :func:`jaxdem.simulate` runs -- ``/jax/core/compile/jaxpr_trace_duration``
  (one per trace, with ``fun_name``) and
  ``/jax/core/compile/backend_compile_duration`` (one per XLA compilation).
  After one warm-up run of a variant, runs that change only numbers must
  record none of either.  Positive controls (a new number of replicas, of
  channels, a new dtype) must trace the engine's ``chunk`` again, which shows
  the counter works.
"""

import collections
import math

import jax
import numpy as np
import pytest

import jaxdem as jd
from jaxdem.engine import run_chunk, run_sampled
from jaxdem import initial_ensemble, simulate

N, C, O, G, B = 13, 7, 9, 11, 17
#: Sizes of the event loop's own packed arrays (jaxdem.engine): 1 and 2 (pairs),
#: 3 int rows per disk (partner, stamp, count), 4 and 5 float rows per disk
#: (positions, velocities, flight start), 5 float and 6 int accumulator rows per
#: replica (clock, elapsed, flight length, virial, min separation; status,
#: collisions, events, last pair i, j, flights).
LOOP_DIMS = {1, 2, 3, 4, 5, 6}
OPTIONAL_DIMS = {"thermal": {C}, "diffusion": {O, G}, "speed_bins": {B}}
THERMAL_PRIMS = {"exp", "expm1"}
SLICE_PRIMS = {"ceil"}
CORE_FIELDS = ("position", "velocity", "box_length", "overlap_tol_sq", "event_time",
               "event_partner", "event_stamp", "collision_count", "flight_age", "status")


def _scene(**kw):
    return jd.Scene(N, 0.2, **kw)


SCENES = {
    "dynamics": _scene(),
    "thermal": _scene(bifo=(0.1, 0.3, 1.0, 3.0, 10.0, 30.0), sigma=(math.inf,)),
    "slices": _scene(bifo=(0.1, 0.3, 1.0, 3.0, 10.0, 30.0), sigma=(math.inf,), slices=3),
    "diffusion": _scene(diffusion=True, diffusion_lags=G, diffusion_origins=O),
    "speed_bins": _scene(speed_bins=B),
}


def _walk(jaxpr, shapes, prims):
    for v in list(jaxpr.invars) + list(jaxpr.constvars):
        shapes.add(tuple(v.aval.shape))
    for eqn in jaxpr.eqns:
        prims[eqn.primitive.name] += 1
        for v in list(eqn.invars) + list(eqn.outvars):
            aval = getattr(v, "aval", None)
            if aval is not None and hasattr(aval, "shape"):
                shapes.add(tuple(aval.shape))
        for param in eqn.params.values():
            for sub in (param if isinstance(param, (tuple, list)) else (param,)):
                if hasattr(sub, "jaxpr") and hasattr(sub.jaxpr, "eqns"):   # ClosedJaxpr
                    _walk(sub.jaxpr, shapes, prims)
                elif hasattr(sub, "eqns"):                                  # Jaxpr
                    _walk(sub, shapes, prims)


def _one_replica(scene):
    state, _ = initial_ensemble(scene, 2, seed=0)
    return jax.tree_util.tree_map(lambda x: x[0], state)


def _traced(scene, sampled=False):
    """(shapes, primitive counts, output tally) of the traced chunk of one replica."""
    state = _one_replica(scene)
    fn = run_sampled(scene) if sampled else run_chunk(scene)
    closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(state, 5, 500)
    shapes, prims = set(), collections.Counter()
    _walk(closed.jaxpr, shapes, prims)
    return state, shapes, prims, out_shape[1]


def _dims(shapes):
    return {d for s in shapes for d in s}


def _optional_dims_present(shapes):
    dims = _dims(shapes)
    return {part for part, marks in OPTIONAL_DIMS.items() if dims & marks}


# --------------------------------------------------------------------------- pytrees and jaxprs


def test_dynamics_only_scene_has_none_of_the_optional_parts():
    state, shapes, prims, tally = _traced(SCENES["dynamics"])
    assert state.thermal is None and state.diffusion is None and state.speed_bin_width is None
    assert tally.thermal is None and tally.diffusion is None and tally.speed_bins is None
    assert len(jax.tree_util.tree_leaves(state)) == len(CORE_FIELDS)
    assert _optional_dims_present(shapes) == set(), sorted(shapes)
    # only disk-, pair-, field- and scalar-shaped arrays
    assert _dims(shapes) <= LOOP_DIMS | {N}, sorted(shapes)
    assert not (set(prims) & (THERMAL_PRIMS | SLICE_PRIMS | {"rem"})), sorted(prims)


def test_thermal_alone_adds_only_channel_arrays():
    state, shapes, prims, tally = _traced(SCENES["thermal"])
    assert state.diffusion is None and state.speed_bin_width is None
    assert tally.diffusion is None and tally.speed_bins is None
    assert tally.thermal is not None and tally.thermal.slices is None
    assert tally.thermal.flux.shape == (C,)
    th = state.thermal
    assert th.deviation.shape == (N, C) and th.age.shape == (N,) and th.rate.shape == (C,)
    assert _optional_dims_present(shapes) == {"thermal"}, sorted(shapes)
    assert set(prims) & THERMAL_PRIMS and not set(prims) & SLICE_PRIMS, sorted(prims)


def test_thermal_without_slices_carries_no_slice_bookkeeping():
    """A thermal scene without slices has no slice spacing in its state (and no
    slice tally, no crossing code: see test_thermal_adds_only_channel_arrays)."""
    state = _one_replica(SCENES["thermal"])
    assert state.thermal.slice_spacing is None
    assert _one_replica(SCENES["slices"]).thermal.slice_spacing is not None


def test_slices_add_only_the_slice_tally_and_crossing_code():
    base_state, base_shapes, base_prims, base_tally = _traced(SCENES["thermal"])
    state, shapes, prims, tally = _traced(SCENES["slices"])
    assert tally.thermal.slices is not None and tally.thermal.slices.shape == (C,)
    # slices add the slice spacing to the state and the slice sums to the tally
    assert len(jax.tree_util.tree_leaves(state)) == len(jax.tree_util.tree_leaves(base_state)) + 1
    assert len(jax.tree_util.tree_leaves(tally)) == len(jax.tree_util.tree_leaves(base_tally)) + 1
    assert set(prims) & SLICE_PRIMS, sorted(prims)
    assert _optional_dims_present(shapes) == {"thermal"}


def test_diffusion_alone_adds_only_its_buffers():
    for sampled in (False, True):   # equilibration chunks and measurement samples
        state, shapes, prims, tally = _traced(SCENES["diffusion"], sampled=sampled)
        assert state.thermal is None and state.speed_bin_width is None
        assert tally.thermal is None and tally.speed_bins is None
        d = state.diffusion
        assert d.image.shape == (N, 2) and d.origin_position.shape == (O, 2, N)
        assert d.origin_velocity.shape == (O, 2, N) and d.origin_sample.shape == (O,)
        assert tally.diffusion.msd.shape == (G, 3) and tally.diffusion.vacf.shape == (G, 2)
        assert not set(prims) & (THERMAL_PRIMS | SLICE_PRIMS), sorted(prims)
        assert _optional_dims_present(shapes) <= {"diffusion"}, sorted(shapes)
        if sampled:
            assert {O, G} <= _dims(shapes)


def test_speed_bins_alone_add_only_bin_arrays():
    state, shapes, prims, tally = _traced(SCENES["speed_bins"])
    assert state.thermal is None and state.diffusion is None
    assert state.speed_bin_width.shape == ()
    assert tally.thermal is None and tally.diffusion is None
    assert tally.speed_bins.flights.shape == (B,)
    assert _optional_dims_present(shapes) == {"speed_bins"}, sorted(shapes)
    assert not set(prims) & (THERMAL_PRIMS | SLICE_PRIMS), sorted(prims)


def test_each_part_adds_leaves_only_for_itself():
    plain = len(jax.tree_util.tree_leaves(_one_replica(SCENES["dynamics"])))
    added = {name: len(jax.tree_util.tree_leaves(_one_replica(SCENES[name]))) - plain
             for name in ("thermal", "diffusion", "speed_bins")}
    # ThermalState: deviation, age, rate (slice_spacing only with slices);
    # DiffusionState: image, origin position / velocity / sample, sample, interval;
    # speed bins: the bin width.
    assert added == {"thermal": 3, "diffusion": 6, "speed_bins": 1}


# --------------------------------------------------------------------------- recompilation

TRACE_EVENT = "/jax/core/compile/jaxpr_trace_duration"
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


class CompileLog:
    """Records every trace and every XLA compilation while active."""

    def __init__(self):
        self.events = []

    def __call__(self, event, duration, **kwargs):
        if event in (TRACE_EVENT, COMPILE_EVENT):
            self.events.append(("trace" if event == TRACE_EVENT else "compile",
                                kwargs.get("fun_name")))

    def __enter__(self):
        jax.monitoring.register_event_duration_secs_listener(self)
        return self

    def __exit__(self, *exc):
        jax.monitoring.unregister_event_duration_listener(self)

    def traced(self, name):
        """Traces of ``name`` (or of its sharded wrapper ``name_sharded``, which
        simulate() compiles when the replicas are split over several devices)."""
        return sum(1 for kind, fun in self.events
                   if kind == "trace" and fun in (name, f"{name}_sharded"))

    @property
    def compiles(self):
        return [fun for kind, fun in self.events if kind == "compile"]


def _run(scene, replicas=3, collisions=6.0, equilibrate=0.0, seed=0):
    return simulate(scene, replicas=replicas, collisions_per_particle=collisions,
                    equilibrate=equilibrate, seed=seed, progress=False)


# (warm-up scene, [scenes / run settings that change only numbers])
NUMERIC_CHANGES = {
    "dynamics": (jd.Scene(16, 0.3), [
        (jd.Scene(16, 0.2), {}),
        (jd.Scene(16, 0.45), {}),              # lattice initial state instead of RSA
        (jd.Scene(16, 0.3), dict(collisions=17.0, equilibrate=3.0, seed=5)),
    ]),
    "thermal": (jd.Scene(16, 0.3, bifo=(0.1, 1.0)), [
        (jd.Scene(16, 0.3, bifo=(3.0, 1e6)), {}),
        (jd.Scene(16, 0.2, bifo=(1e-6,), sigma=(0.0,)), {}),
        (jd.Scene(16, 0.3, sigma=(math.inf, 2.5)), dict(collisions=11.0)),
    ]),
    "slices": (jd.Scene(16, 0.3, bifo=(0.1,), slices=2), [
        (jd.Scene(16, 0.3, bifo=(0.1,), slices=7), {}),   # K travels as L/K
        (jd.Scene(16, 0.25, sigma=(0.0,), slices=3), {}),
    ]),
    "diffusion": (jd.Scene(16, 0.3, diffusion=True, diffusion_lags=9, diffusion_origins=3), [
        (jd.Scene(16, 0.2, diffusion=True, diffusion_lags=9, diffusion_origins=3), {}),
        (jd.Scene(16, 0.3, diffusion=True, diffusion_lags=9, diffusion_origins=3,
                  sample_interval=0.07, fit_window=(1.0, 2.0)), dict(collisions=9.0)),
    ]),
    "speed_bins": (jd.Scene(16, 0.3, speed_bins=4), [
        (jd.Scene(16, 0.22, speed_bins=4), dict(seed=2)),
    ]),
    # (horizons fixed: with "auto", nu = 0.3 -> 0.5 at N = 16 crosses the rule's
    # threshold, and the horizon kind is compiled in, like the dtype)
    "float32": (jd.Scene(16, 0.3, dtype="float32", horizons="pair"), [
        (jd.Scene(16, 0.5, dtype="float32", horizons="pair"), {}),
    ]),
    "row horizons": (jd.Scene(16, 0.6, horizons="row"), [
        (jd.Scene(16, 0.5, horizons="row"), {}),
    ]),
}


@pytest.fixture(scope="module")
def numeric_change_logs():
    """Per variant: warm up once, then record what the numeric-only changes trace/compile."""
    logs = {}
    for variant, (warm, changes) in NUMERIC_CHANGES.items():
        _run(warm)
        with CompileLog() as log:
            for scene, settings in changes:
                _run(scene, **settings)
        logs[variant] = log
    return logs


@pytest.mark.parametrize("variant", list(NUMERIC_CHANGES))
def test_engine_is_not_retraced_when_only_numbers_change(numeric_change_logs, variant):
    """The engine's jitted functions (``chunk``, ``sampled``, ``_predict_all``) are
    traced once per variant: nu (box length), BiFo / sigma values (rates, 0 and inf
    included), the number of slices K, the sample interval and fit window, the run
    length, equilibration and seed all travel as traced values."""
    log = numeric_change_logs[variant]
    for name in ("chunk", "sampled", "predict_all"):
        assert log.traced(name) == 0, f"{name} retraced: {log.events}"
    assert not [f for f in log.compiles if f in ("jit(chunk)", "jit(sampled)", "jit(predict_all)",
                                                 "jit(chunk_sharded)", "jit(sampled_sharded)")]


def test_nothing_at_all_is_compiled_when_only_numbers_change(numeric_change_logs):
    """Stricter: not a single XLA compilation (engine or host-side helper) after warm-up,
    in any variant.  Reports every offender with the variant it showed up in."""
    offenders = {variant: dict(collections.Counter(log.compiles))
                 for variant, log in numeric_change_logs.items() if log.compiles}
    assert offenders == {}, (
        f"compiled again although only numbers changed: {offenders}.  'jit(scan)' is "
        "ensemble.initial_ensemble's eager jax.lax.map(lambda args: _predict_all(*args), ...): "
        "a new lambda per call gives the scan a new jaxpr, so XLA compiles it on every "
        "simulate() call (~0.5 s on 2 cores).  Fix: a module-level jitted helper, e.g. "
        "jax.jit(partial(jax.lax.map, _predict_all_tuple), static_argnames='batch_size').")


def test_shape_changes_do_retrace_positive_control():
    """The counter works: a new replica count or channel count traces ``chunk`` anew."""
    # shapes no other test uses (N = 17), so both runs below are new to this process
    _run(jd.Scene(17, 0.3))
    with CompileLog() as log:
        _run(jd.Scene(17, 0.3), replicas=7)                                  # R: 3 -> 7
        _run(jd.Scene(17, 0.3, bifo=(0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)))      # C = 7
    assert log.traced("chunk") == 2, log.events


def test_overlap_tolerance_change_does_not_recompile():
    """The overlap tolerance travels in the state (EngineState.overlap_tol_sq), like
    the box length: a new value traces nothing."""
    _run(jd.Scene(16, 0.3, overlap_tolerance=1.1e-8))
    with CompileLog() as log:
        _run(jd.Scene(16, 0.3, overlap_tolerance=3.3e-8))
    assert log.traced("chunk") == 0, log.events


@pytest.mark.parametrize("scene", [jd.Scene(23, 0.3), jd.Scene(27, 0.3, diffusion=True),
                                   jd.Scene(29, 0.3, restitution=0.9, shear_rate=0.45)],
                         ids=["dynamics", "sampled", "inelastic-sheared"])
def test_the_timed_chunks_compile_nothing(scene, monkeypatch):
    """Everything a run compiles is compiled before its chunks are timed, so
    ``measure_seconds`` (and ``collisions_per_second``) time the physics.  The first
    chunk used to move the state onto the compiled chunk's input shardings itself,
    compiling small copy programs inside the first measured interval (``_multi_slice``,
    splitting the replicas over the devices: a fresh process's short runs read 3-30x
    slow).  Four replicas, which split over two devices without padding (padding
    placed them already); disk counts of their own, so no earlier test has compiled
    these shapes."""
    from jaxdem import driver

    real = driver._Run._advance          # one timed chunk's call of the compiled chunk
    seen = {"compiles": []}

    def logged(self, *args, **kwargs):
        with CompileLog() as log:
            out = real(self, *args, **kwargs)
        seen["compiles"] += log.compiles
        return out

    monkeypatch.setattr(driver._Run, "_advance", logged)
    result = _run(scene, replicas=4, collisions=4.0)
    assert np.all(np.asarray(result.status) == jd.Status.OK)
    assert seen["compiles"] == [], seen["compiles"]
