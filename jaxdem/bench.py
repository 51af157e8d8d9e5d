"""``jaxdem bench``: aggregate collisions per second, and the NumPy reference beside it.

Contract: timings are taken after compilation (compile time is reported on
its own as ``compile_seconds``) and after one untimed one-collision warm-up
run of the same case; every case runs from the same kind of initial
state as ``jaxdem simulate`` with no equilibration.  The NumPy reference
(:mod:`jaxdem.reference`, an O(N^2)-per-collision oracle written for clarity)
runs in the same process on one replica of the same scene, so the ratio is
measured on the same machine at the same moment.  Speed is never asserted in
tests; this command prints it.

JSON keys per case (later versions add keys, never rename them): ``n``, ``nu``,
``replicas``, ``dtype``, ``collisions_per_particle``, ``collisions_total``,
``wall_seconds``, ``compile_seconds``, ``collisions_per_second``,
``reference_collisions_per_second``, ``speedup_vs_reference``,
``healthy_replicas``, ``machine``, and

* ``devices``: devices the replicas were split over (``--devices``, see
  :mod:`jaxdem.sharding`; on a CPU host they are forced host devices, one thread
  each);
* ``events_per_collision``: popped events (collisions + stale + horizon) per
  collision, over one extra chunk of N collisions per replica after the run;
* ``parallel_events``: the lanes of the rounds a device ran (``--parallel-events
  K|auto``, ``Scene.lanes_for``; 0: one event per loop iteration) and
  ``events_per_round``: the events a round of parallel events took on average over
  that chunk (:mod:`jaxdem.rounds`; null without rounds, 1 for a batch that "auto"
  runs in the batched layout);
* ``state_bytes_per_replica``: the EngineState of one replica;
  ``memory_bytes_per_replica``: the compiled chunk's arguments + outputs +
  temporaries (XLA's memory analysis) over the replicas of one device;
* ``ns_per_collision``: wall time per collision of the ensemble (wall /
  collisions, i.e. 1e9 / collisions_per_second) and ``ns_per_collision_per_disk``
  the same over N: the engine's cost per collision is O(N) (one argmin and two
  rows of N pairs per event), so the latter levels off at large N.

``--growth`` runs the N sweep 16 .. 1024 (``--growth-ns`` to change it) at the
given nu, replicas and dtype and prints one row per N; each replica does at
least 5000 collisions (``--collisions`` is raised to 10^4 / N per particle
where smaller) so that small N are not timing the host loop, and the reference
is skipped above N = 256, where its O(N^2) collisions take minutes.

The CLI registers the bench flags with :func:`add_bench_arguments`; the module
also runs on its own: ``python -m jaxdem.bench --devices 2 --n 64 --nu 0.6``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import sys
import time

import numpy as np

from .scene import HORIZONS, NEIGHBOURS

__all__ = ["run_bench", "machine_description", "event_kernels", "full_arrays_per_event",
           "lanes_argument",
           "STANDARD_CASES", "GROWTH_NS",
           "add_bench_arguments", "main"]

STANDARD_CASES = [
    dict(n=n, nu=nu, replicas=r, dtype=dt)
    for dt, n, nu, r in itertools.product(("float64", "float32"), (64, 256), (0.3, 0.6),
                                          (1, 64, 1024))
]

#: Largest N the NumPy reference runs for by default (its pair arrays are O(N^2):
#: about 75 MB at N = 1024, 1.2 GB at 4096).
REFERENCE_MAX_DISKS = 1024

#: Disk counts of ``--growth``.
GROWTH_NS = (16, 32, 64, 128, 256, 512, 1024)


def add_bench_arguments(bench: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The flags of ``jaxdem bench`` (the CLI's subparser, or a standalone parser)."""
    bench.add_argument("--n", type=int, help="number of disks (default: standard table)")
    bench.add_argument("--nu", type=float)
    bench.add_argument("--replicas", type=int)
    bench.add_argument("--dtype", choices=["float64", "float32"])
    bench.add_argument("--collisions", type=float, default=None,
                       help="collisions per particle per replica (default 20)")
    bench.add_argument("--reference-collisions", type=int, default=2000,
                       help="collisions the NumPy reference runs for its rate")
    bench.add_argument("--reference", action=argparse.BooleanOptionalAction, default=None,
                       help="run the NumPy reference beside each case (O(N^2) memory and time "
                            f"per collision; default: for N <= {REFERENCE_MAX_DISKS} only)")
    bench.add_argument("--devices", type=int, default=None,
                       help="split the replicas over this many devices (default and 0: all "
                            "local devices, on a CPU one per core; 1: one device)")
    bench.add_argument("--growth", action="store_true",
                       help="sweep N = 16 .. 1024 at the given nu / replicas / dtype")
    bench.add_argument("--growth-ns", type=str, default=None,
                       help="comma-separated N values for --growth")
    bench.add_argument("--horizons", choices=HORIZONS, default="auto",
                       help="periodic-image horizons per pair or per row (Scene.horizons)")
    bench.add_argument("--neighbours", choices=NEIGHBOURS, default="auto",
                       help="partner search: all pairs or a cell grid (Scene.neighbours)")
    bench.add_argument("--parallel-events", type=lanes_argument, default="auto",
                       metavar="K|auto",
                       help="rounds of up to K events at once (Scene.parallel_events; "
                            "cells, the same collisions); 0: one event per loop "
                            "iteration; auto (default): as jaxdem simulate")
    bench.add_argument("--json", action="store_true", help="one JSON object per case on stdout")
    return bench


def machine_description() -> str:
    import jax

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    devices = jax.devices()
    return (f"{cpu}, {os.cpu_count()} cores; jax {jax.__version__} on "
            f"{devices[0].platform} ({len(devices)} device(s): {devices[0].device_kind})")


def _reference_rate(n, nu, collisions, seed=0):
    from .initial import hunt_velocities, initial_positions
    from .reference import reference_run
    from .scene import Scene

    scene = Scene(n, nu)
    rng = np.random.default_rng(seed)
    pos = initial_positions(n, scene.box_length, rng)
    vel = hunt_velocities(n, rng)
    t0 = time.perf_counter()
    reference_run(pos, vel, scene.box_length, collisions)
    return collisions / (time.perf_counter() - t0)


def _events_per_collision(scene, state, devices):
    """(events per collision, events per round or None) over one more chunk of N
    collisions per replica from ``state`` (rounds: ``Scene.parallel_events``)."""
    from .driver import batched, event_budget
    from .engine import run_chunk

    m = max(scene.n_disks, 16)
    fn = batched(run_chunk(scene), tuple(devices) if devices else None)
    _, tally = fn(state, np.int32(m), np.int32(event_budget(m, scene)))
    events = float(np.sum(np.asarray(tally.events, np.float64)))
    collisions = float(np.sum(np.asarray(tally.collisions, np.float64)))
    per_round = (None if tally.rounds is None else
                 events / max(1.0, float(np.sum(np.asarray(tally.rounds, np.float64)))))
    return (events / collisions if collisions else float("nan")), per_round


def _memory(scene, state, devices):
    """(state bytes per replica, compiled arguments + outputs + temporaries per replica)."""
    import jax

    from .driver import compile_ensemble

    replicas = state.status.shape[0]
    state_bytes = sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(state)) / replicas
    try:
        compiled, _ = compile_ensemble(scene, state,
                                                devices=tuple(devices) if devices else None)
        mem = compiled.memory_analysis()
        total = mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes
        per_device = replicas / (len(devices) if devices else 1)
        return state_bytes, total / per_device
    except Exception:  # memory analysis is backend-dependent
        return state_bytes, float("nan")


def lanes_argument(text):
    """``--parallel-events`` of ``simulate`` and ``bench``: "auto" or a whole number
    of lanes K (the range is the Scene's to check)."""
    if text.strip() == "auto":
        return "auto"
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"parallel-events must be 'auto' or a whole number of lanes, got {text!r}") from None


def bench_case(n, nu, replicas, dtype, collisions_per_particle=20.0, reference_collisions=2000,
               devices=None, reference=True, horizons="auto", neighbours="auto",
               parallel_events="auto"):
    from .driver import simulate
    from .sharding import replicas_per_device

    scene = _case_scene(n, nu, dtype, horizons, neighbours, parallel_events)
    devices = tuple(devices) if devices else None
    n_dev = len(devices) if devices else 1
    # Warm-up (not timed): the first execution on several host devices starts
    # their threads (~0.2 s), which would dominate short cases.
    warm = simulate(scene, replicas=replicas, collisions_per_particle=2.0 / n,
                    equilibrate=0.0, seed=1, progress=False, devices=devices)
    result = simulate(scene, replicas=replicas, collisions_per_particle=collisions_per_particle,
                      equilibrate=0.0, seed=0, progress=False, devices=devices)
    ref_rate = float("nan")
    if reference:
        # The reference is O(N^2) per collision: cap its work to ~ the same few seconds.
        ref_coll = max(20, min(reference_collisions, int(2000 * (64 / n) ** 2)))
        ref_rate = _reference_rate(n, nu, ref_coll)
    rate = result.collisions_total / result.measure_seconds
    state_bytes, memory_bytes = _memory(scene, result.final_state, devices)
    per_collision, per_round = _events_per_collision(scene, result.final_state, devices)
    return {
        "n": n, "nu": nu, "replicas": replicas, "dtype": dtype,
        "horizons": "cell" if scene.cells else ("row" if scene.row_horizons else "pair"),
        "neighbours": "cells" if scene.cells else "all-pairs",
        "collisions_per_particle": collisions_per_particle,
        "collisions_total": result.collisions_total,
        "wall_seconds": result.wall_seconds,
        "compile_seconds": warm.compile_seconds,   # the first (cold) compilation
        "collisions_per_second": rate,
        "reference_collisions_per_second": ref_rate if reference else None,
        "speedup_vs_reference": rate / ref_rate if reference else None,
        "healthy_replicas": int(np.sum(result.healthy)),
        "devices": n_dev,
        "events_per_collision": per_collision,
        "parallel_events": scene.lanes_for(replicas_per_device(replicas, n_dev)),
        "events_per_round": per_round,
        "state_bytes_per_replica": state_bytes,
        "memory_bytes_per_replica": memory_bytes,
        "ns_per_collision": 1e9 * result.wall_seconds / result.collisions_total,
        "ns_per_collision_per_disk": 1e9 * result.wall_seconds / result.collisions_total / n,
    }


def _fmt(value, spec):
    return "-" if value is None or (isinstance(value, float) and np.isnan(value)) else \
        format(value, spec)


def _wants_reference(args, n, growth) -> bool:
    choice = getattr(args, "reference", None)
    if choice is not None:
        return bool(choice)
    return n <= (256 if growth else REFERENCE_MAX_DISKS)


def _case_scene(n, nu, dtype, horizons="auto", neighbours="auto", parallel_events="auto"):
    """The scene of one bench case (validated on construction)."""
    from .scene import Scene

    return Scene(n, nu, dtype=dtype, horizons=horizons, neighbours=neighbours,
                 parallel_events=parallel_events)


def _check_cases(cases, collisions_per_particle, reference_collisions, growth, **scene_kw):
    """Every case's scene (built as :func:`bench_case` builds it) and run length checked
    before the first one compiles (one line naming the parameter, as ``simulate`` does)."""
    import math

    from .resources import check_run

    if not (math.isfinite(collisions_per_particle) and collisions_per_particle > 0):
        raise ValueError(f"--collisions must be a finite number > 0 (collisions per particle), "
                         f"got {collisions_per_particle:g}")
    if reference_collisions < 20:
        raise ValueError(f"--reference-collisions must be an integer >= 20, got "
                         f"{reference_collisions}")
    for case in cases:
        scene = _case_scene(case["n"], case["nu"], case["dtype"], **scene_kw)
        cpp = max(collisions_per_particle, 1e4 / case["n"]) if growth else collisions_per_particle
        check_run(scene, case["replicas"], cpp, 0.0)


def run_bench(args) -> int:
    from .driver import resolve_devices
    from .sharding import device_request

    requested = device_request(getattr(args, "devices", None))
    growth = getattr(args, "growth", False)
    single = any(v is not None for v in (args.n, args.nu, args.replicas, args.dtype))
    if growth:
        ns = GROWTH_NS
        if getattr(args, "growth_ns", None):
            try:
                ns = tuple(int(v) for v in args.growth_ns.split(","))
            except ValueError:
                raise ValueError(f"--growth-ns must be a comma-separated list of disk counts, "
                                 f"got {args.growth_ns!r}") from None
        cases = [dict(n=n, nu=args.nu if args.nu is not None else 0.6,
                      replicas=args.replicas if args.replicas is not None else 64,
                      dtype=args.dtype or "float64") for n in ns]
    elif single:
        cases = [dict(n=args.n if args.n is not None else 64,
                      nu=args.nu if args.nu is not None else 0.6,
                      replicas=args.replicas if args.replicas is not None else 64,
                      dtype=args.dtype or "float64")]
    else:
        cases = STANDARD_CASES
    cpp = args.collisions if args.collisions is not None else 20.0
    scene_kw = dict(horizons=getattr(args, "horizons", "auto"),
                    neighbours=getattr(args, "neighbours", "auto"),
                    parallel_events=getattr(args, "parallel_events", "auto"))
    _check_cases(cases, cpp, args.reference_collisions, growth, **scene_kw)
    machine = machine_description()
    if not args.json:
        print(f"# machine: {machine}")
        print(f"# {len(cases)} case{'s' if len(cases) != 1 else ''} (one row each as it "
              f"ends; the standard table takes ~3 min on 2 cores), {cpp:g} collisions per "
              f"particle per replica, no equilibration, timed after compile; replicas over "
              f"the devices of column dev")
        print(f"{'dtype':>8s} {'hz':>4s} {'N':>5s} {'nu':>5s} {'R':>5s} {'dev':>3s} "
              f"{'collisions':>11s} {'wall s':>8s} "
              f"{'coll/s':>10s} {'compile s':>9s} {'ref coll/s':>10s} {'ratio':>8s} "
              f"{'ev/coll':>7s} {'ns/coll':>8s} {'ns/c/N':>6s} {'B/replica':>10s}")
    for case in cases:
        case_cpp = max(cpp, 1e4 / case["n"]) if growth else cpp
        devices = resolve_devices(requested, case["replicas"])
        row = bench_case(**case, collisions_per_particle=case_cpp,
                         reference_collisions=args.reference_collisions, devices=devices,
                         reference=_wants_reference(args, case["n"], growth), **scene_kw)
        row["machine"] = machine
        if args.json:
            print(json.dumps({k: (None if isinstance(v, float) and np.isnan(v) else v)
                              for k, v in row.items()}))
        else:
            print(f"{row['dtype']:>8s} {row['horizons']:>4s} {row['n']:5d} {row['nu']:5.2f} "
                  f"{row['replicas']:5d} {row['devices']:3d} "
                  f"{row['collisions_total']:11d} {row['wall_seconds']:8.3f} "
                  f"{row['collisions_per_second']:10.3g} {row['compile_seconds']:9.2f} "
                  f"{_fmt(row['reference_collisions_per_second'], '10.3g')} "
                  f"{_fmt(row['speedup_vs_reference'], '8.1f')} "
                  f"{row['events_per_collision']:7.3f} {row['ns_per_collision']:8.0f} "
                  f"{row['ns_per_collision_per_disk']:6.2f} "
                  f"{_fmt(row['memory_bytes_per_replica'], '10.0f')}")
        sys.stdout.flush()
    return 0


def main(argv=None) -> int:
    parser = add_bench_arguments(argparse.ArgumentParser(
        prog="python -m jaxdem.bench", description=__doc__.splitlines()[0]))
    args = parser.parse_args(argv)
    try:
        return run_bench(args)
    except ValueError as exc:
        sys.stderr.write(f"jaxdem: error: {exc}\n")
        return 2


if __name__ == "__main__":
    sys.exit(main())


def _computations(text: str) -> dict:
    """The optimized HLO ``text`` as {computation name: its instruction lines}."""
    computations, current = {}, None
    for line in text.splitlines():
        if line and not line.startswith(" ") and line.rstrip().endswith("{"):
            words = line.split()
            current = (words[1] if words[0] == "ENTRY" else words[0]).lstrip("%")
            computations[current] = []
        elif line.startswith("}"):
            current = None
        elif current is not None and line.strip():
            computations[current].append(line.strip())
    return computations


def _innermost_bodies(text: str, computations: dict):
    """The bodies of the ``while`` loops that hold no loop themselves (the event
    loop, the rounds' loop, an observer's small loops), by name."""
    import re

    for body in dict.fromkeys(re.findall(r"body=%([\w.\-]+)", text)):
        lines = computations.get(body, [])
        if not any(" while(" in line for line in lines):
            yield body, lines


def _compiled_text(scene, replicas: int, sampled: bool) -> str:
    from .driver import batched
    from .engine import run_chunk, run_sampled
    from .ensemble import initial_ensemble

    state, _ = initial_ensemble(scene, replicas, seed=0)
    fn = batched(run_sampled(scene) if sampled else run_chunk(scene))
    return fn.lower(state, np.int32(1), np.int32(1)).compile().as_text()


_INSTRUCTION = r"= (\S+) ([a-z][\w-]*)\("
_FUSED_CALL = r"calls=%([\w.\-]+)"     # a fusion's computation
_IGNORED = {"parameter", "constant", "tuple", "get-tuple-element", "bitcast"}


def event_kernels(scene, replicas: int = 64, sampled: bool = False) -> dict:
    """The kernels XLA emits for one event of the batched loop of ``scene``.

    Compiles ``jit(vmap(run_chunk(scene)))`` (or the sampled chunk) with the
    engine's compiler options for ``replicas`` replicas and reads the optimized
    HLO: the event is the body of the innermost ``while`` whose body holds the
    row (the fusion with a (2, N, R) output that divides).  Returns
    ``{"kernels": n, "row_fusions": m, "kinds": {op: count}}`` where a kernel is
    any instruction of that body other than parameters, constants, tuples,
    get-tuple-element and bitcasts (each becomes a call of its own on XLA:CPU).
    A refactor that splits the row into several loops (``row_fusions`` > 1) or
    adds per-event kernels shows up here without timing anything
    (``tests/test_kernel_budget.py`` holds the counts against a budget).
    """
    import re
    from collections import Counter

    from .layout import tile_shape

    text = _compiled_text(scene, replicas, sampled)
    computations = _computations(text)
    instruction = re.compile(_INSTRUCTION)
    fused = re.compile(_FUSED_CALL)
    row_shape = f"[2,{scene.n_disks},{tile_shape(replicas, scene.n_disks)[1]}]"
    for _, lines in _innermost_bodies(text, computations):
        kinds, rows = Counter(), 0
        for line in lines:
            match = instruction.search(line)
            if not match or match.group(2) in _IGNORED:
                continue
            kinds[match.group(2)] += 1
            callee = fused.search(line)
            if (match.group(2) == "fusion" and match.group(1).startswith(("f64" + row_shape,
                                                                          "f32" + row_shape))
                    and callee and any(" divide(" in x for x in computations.get(callee.group(1), []))):
                rows += 1
        if rows:
            return {"kernels": sum(kinds.values()), "row_fusions": rows, "kinds": dict(kinds)}
    raise RuntimeError("no event loop body with a row fusion found in the optimized HLO")


def full_arrays_per_event(scene, replicas: int = 1, sampled: bool | None = None) -> list:
    """What an event of ``scene`` computes over whole arrays: O(N) work per event.

    Compiles the chunk (the sampled chunk where the scene samples) for
    ``replicas`` replicas and reads the optimized HLO's innermost loops (the
    event loop; with ``parallel_events`` the rounds' loop).  An instruction there
    whose result has an axis of at least N elements (the disks, the cells, the
    queue's entries; N must exceed the 2 K x candidates slots of a round's rows)
    is O(N) per event unless it updates that array in place (a
    scatter or a dynamic-update-slice, itself or as its fusion's root, which
    XLA does at the cost of the elements written).  Returns those others as
    ``"op dtype[shape] name"`` strings: an empty list is O(1) work per event
    outside the clock resets.  (A (5, N) copy of the disks per event in rows of
    disks of their own sizes made N = 16 384 run 4.8x slower than plain disks;
    ``tests/test_cells.py`` holds the engine's loops to an empty list.)
    """
    import re

    if sampled is None:
        sampled = bool(scene.diffusion or scene.transport or scene.profiles)
    grid = scene.cell_grid
    lane_slots = 2 * scene.lanes_for(replicas) * (grid.candidates if grid is not None else 0)
    if scene.n_disks <= lane_slots:
        raise ValueError(f"n_disks must exceed the rounds' candidate slots (2 K x "
                         f"candidates = {lane_slots}) to tell them from all disks")
    text = _compiled_text(scene, replicas, sampled)
    computations = _computations(text)
    instruction = re.compile(r"^(?:ROOT )?%?([\w.\-]+) = (\w+)\[([0-9,]*)\]\S* ([a-z][\w-]*)\(")
    fused = re.compile(_FUSED_CALL)
    in_place = ("scatter", "dynamic-update-slice")
    found = []
    for _, lines in _innermost_bodies(text, computations):
        for line in lines:
            match = instruction.search(line)
            if not match or match.group(4) in _IGNORED | set(in_place):
                continue
            dims = [int(d) for d in match.group(3).split(",") if d]
            if not dims or max(dims) < scene.n_disks:
                continue
            callee = fused.search(line)
            root = next((x for x in computations.get(callee.group(1), []) if x.startswith("ROOT")),
                        "") if callee else ""
            if match.group(4) == "fusion" and any(f" {op}(" in root for op in in_place):
                continue
            found.append(f"{match.group(4)} {match.group(2)}[{match.group(3)}] {match.group(1)}")
    return found
