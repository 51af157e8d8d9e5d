"""Where the time of one event goes: per-kernel profile of the compiled ensemble chunk.

Usage::

    python scripts/profile_engine.py --n 64 --nu 0.6 --replicas 64            # op table
    python scripts/profile_engine.py --n 64 --nu 0.6 --replicas 64 --hlo out/ # + HLO text
    python scripts/profile_engine.py --n 65536 --replicas 1 --neighbours cells \
        --parallel-events 64                                  # per round of parallel events
    python scripts/profile_engine.py --n 64 --nu 0.3 --walls bumpy --gravity 0.05 # a channel
    python scripts/profile_engine.py --plain ...                               # vmap of the
                                                        # single-replica loop, for comparison

It compiles exactly what ``jaxdem simulate`` compiles (``jit(vmap(run_chunk))``,
which dispatches to the batched (N, R) loop), runs one chunk under
``jax.profiler`` with XLA:CPU's per-kernel trace events switched on
(``--xla_cpu_enable_xprof_traceme``, set below before JAX starts), and prints

* the kernels (XLA fusions, scatters, copies) of the event loop with their
  calls, mean microseconds per call and share of the loop; the trace events
  add ~0.3 us per kernel, so small kernels look slower than they are -- the
  untraced rate is printed beside it;
* events per collision, microseconds per batched event, and for the row kernel
  (the (2, N, R) pair predictions, the one that names ``N x R x 2`` slots)
  nanoseconds and cycles per pair slot at the nominal clock;
* with ``--hlo DIR``: the optimized HLO (``compile().as_text()``) and the
  lowered StableHLO (``lower().as_text()``) for reading fusion decisions.

On a shared machine pin it to a core (``taskset -c 1 python ...``) and repeat.
"""

from __future__ import annotations

import argparse
import collections
import glob
import os
import sys
import tempfile
import time

os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                           + " --xla_cpu_enable_xprof_traceme=true").strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402

import jaxdem as jd  # noqa: E402
from jaxdem import event_budget, initial_ensemble  # noqa: E402
from jaxdem.engine import compiler_options  # noqa: E402

SKIP = ("while", "ThunkExecutor", "end:", "$", "Pjit", "PjRt", "ThreadpoolListener")


def _clock_hz():
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("cpu MHz"):
                    return float(line.split(":")[1]) * 1e6
    except OSError:
        pass
    return float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--nu", type=float, default=0.6)
    ap.add_argument("--replicas", type=int, default=64)
    ap.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    ap.add_argument("--horizons", default="auto", choices=jd.scene.HORIZONS)
    ap.add_argument("--neighbours", default="auto", choices=jd.scene.NEIGHBOURS)
    ap.add_argument("--bifo", type=float, nargs="*", default=(), help="thermal channels")
    ap.add_argument("--parallel-events", type=int, default=0,
                    help="lanes per round (jaxdem.rounds); the table is then per round")
    ap.add_argument("--collisions", type=int, default=300, help="collisions per replica profiled")
    ap.add_argument("--plain", action="store_true",
                    help="profile jax.vmap of the single-replica loop instead")
    ap.add_argument("--tuned", action="store_true",
                    help="compile with engine.compiler_options() (512-bit vectors on CPU)")
    ap.add_argument("--walls", default="none", help="Scene(walls=...): flat, bumpy, vibrated:A:F")
    ap.add_argument("--gravity", type=float, default=0.0, help="Scene(gravity=...), with walls")
    ap.add_argument("--restitution", type=float, default=1.0)
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("--hlo", help="directory for the HLO texts")
    args = ap.parse_args(argv)

    scene = jd.Scene(args.n, args.nu, dtype=args.dtype, bifo=tuple(args.bifo), horizons=args.horizons,
                     neighbours=args.neighbours, parallel_events=args.parallel_events,
                     walls=args.walls, gravity=args.gravity, restitution=args.restitution)
    state, _ = initial_ensemble(scene, args.replicas, seed=0)
    chunk = jd.run_chunk(scene, fast_batching=not args.plain)
    fn = jax.jit(jax.vmap(chunk, in_axes=(0, None, None)),
                 compiler_options=compiler_options() if args.tuned else None)
    lowered = fn.lower(state, np.int32(1), np.int32(1))
    t0 = time.perf_counter()
    compiled = lowered.compile()
    compile_s = time.perf_counter() - t0
    if args.hlo:
        os.makedirs(args.hlo, exist_ok=True)
        with open(os.path.join(args.hlo, "optimized_hlo.txt"), "w") as fh:
            fh.write(compiled.as_text())
        with open(os.path.join(args.hlo, "lowered_stablehlo.txt"), "w") as fh:
            fh.write(lowered.as_text())

    m = args.collisions
    budget = np.int32(event_budget(m, scene))
    state, _ = compiled(state, np.int32(max(1, m // 3)), budget)      # warm-up
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    out, tally = compiled(state, np.int32(m), budget)
    jax.block_until_ready(out)
    untraced = time.perf_counter() - t0

    trace_dir = tempfile.mkdtemp(prefix="jaxdem_profile_")
    with jax.profiler.trace(trace_dir):
        out, tally = compiled(state, np.int32(m), budget)
        jax.block_until_ready(out)
    path = glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True)[0]
    data = jax.profiler.ProfileData.from_file(path)
    total, calls = collections.Counter(), collections.Counter()
    for plane in data.planes:
        for line in plane.lines:
            for ev in line.events:
                total[ev.name] += ev.duration_ns
                calls[ev.name] += 1

    events = np.asarray(tally.events)
    collisions = int(np.sum(tally.collisions))
    iterations = int(np.max(events))                  # batched events (lockstep)
    if tally.rounds is not None:                      # rounds of parallel events
        iterations = int(np.max(np.asarray(tally.rounds)))
        print(f"# {int(events.sum()) / iterations:.2f} events per round of "
              f"{args.parallel_events} lanes")
    kernels = [(k, v) for k, v in total.items()
               if not k.startswith(SKIP) and calls[k] >= 0.5 * iterations]
    kernels.sort(key=lambda kv: -kv[1])
    loop_ns = sum(v for _, v in kernels)
    print(f"# N = {args.n}, nu = {args.nu}, R = {args.replicas}, {args.dtype}"
          f"{', thermal' if args.bifo else ''}; {'plain vmap' if args.plain else 'batched path'}"
          f"{', tuned' if args.tuned else ''}; compile {compile_s:.2f} s")
    print(f"# {collisions} collisions, {int(events.sum())} events "
          f"({events.sum() / max(collisions, 1):.3f} per collision), {iterations} batched events")
    print(f"# untraced: {collisions / untraced:.4g} collisions/s, "
          f"{1e6 * untraced / iterations:.1f} us per batched event; traced kernels sum to "
          f"{1e-3 * loop_ns / iterations:.1f} us per batched event over {len(kernels)} kernels")
    print(f"{'us/call':>9s} {'calls':>7s} {'share':>6s}  kernel")
    for name, ns in kernels[:args.top]:
        print(f"{ns / calls[name] / 1e3:9.2f} {calls[name]:7d} {100 * ns / loop_ns:5.1f}%  {name}")
    if kernels and not args.plain:
        name, ns = kernels[0]
        slots = 2 * args.n * min(args.replicas, jd.layout.tile_shape(args.replicas, args.n)[1])
        per_call = ns / calls[name]
        print(f"# largest kernel {name!r}: {per_call / slots:.2f} ns = "
              f"{per_call / slots * 1e-9 * _clock_hz():.1f} cycles per pair slot "
              f"({slots} slots per call, traced)")


if __name__ == "__main__":
    sys.exit(main())
