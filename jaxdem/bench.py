"""``jaxdem bench``: aggregate collisions per second, and the NumPy reference beside it.

Contract: timings are taken after compilation (compile time is reported on
its own as ``compile_seconds``); every case runs from the same kind of initial
state as ``jaxdem simulate`` with no equilibration.  The NumPy reference
(:mod:`jaxdem.reference`, an O(N^2)-per-collision oracle written for clarity)
runs in the same process on one replica of the same scene, so the ratio is
measured on the same machine at the same moment.  Speed is never asserted in
tests; this command prints it.
"""

from __future__ import annotations

import itertools
import json
import os
import platform
import sys
import time

import numpy as np

__all__ = ["run_bench", "machine_description", "STANDARD_CASES"]

STANDARD_CASES = [
    dict(n=n, nu=nu, replicas=r, dtype=dt)
    for dt, n, nu, r in itertools.product(("float64", "float32"), (64, 256), (0.3, 0.6),
                                          (1, 64, 1024))
]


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


def bench_case(n, nu, replicas, dtype, collisions_per_particle=20.0, reference_collisions=2000):
    from .ensemble import simulate
    from .scene import Scene

    scene = Scene(n, nu, dtype=dtype)
    result = simulate(scene, replicas=replicas, collisions_per_particle=collisions_per_particle,
                      equilibrate=0.0, seed=0, progress=False)
    # The reference is O(N^2) per collision: cap its work to ~ the same few seconds.
    ref_coll = max(20, min(reference_collisions, int(2000 * (64 / n) ** 2)))
    ref_rate = _reference_rate(n, nu, ref_coll)
    rate = result.collisions_total / result.wall_seconds
    return {
        "n": n, "nu": nu, "replicas": replicas, "dtype": dtype,
        "collisions_per_particle": collisions_per_particle,
        "collisions_total": result.collisions_total,
        "wall_seconds": result.wall_seconds,
        "compile_seconds": result.compile_seconds,
        "collisions_per_second": rate,
        "reference_collisions_per_second": ref_rate,
        "speedup_vs_reference": rate / ref_rate,
        "healthy_replicas": int(np.sum(result.healthy)),
    }


def run_bench(args) -> int:
    single = any(v is not None for v in (args.n, args.nu, args.replicas, args.dtype))
    if single:
        cases = [dict(n=args.n if args.n is not None else 64,
                      nu=args.nu if args.nu is not None else 0.6,
                      replicas=args.replicas if args.replicas is not None else 64,
                      dtype=args.dtype or "float64")]
    else:
        cases = STANDARD_CASES
    cpp = args.collisions if args.collisions is not None else 20.0
    machine = machine_description()
    if not args.json:
        print(f"# machine: {machine}")
        print(f"# {cpp:g} collisions per particle per replica, no equilibration, timed after compile")
        print(f"{'dtype':>8s} {'N':>5s} {'nu':>5s} {'R':>5s} {'collisions':>11s} {'wall s':>8s} "
              f"{'coll/s':>10s} {'compile s':>9s} {'ref coll/s':>10s} {'ratio':>8s}")
    for case in cases:
        row = bench_case(**case, collisions_per_particle=cpp,
                         reference_collisions=args.reference_collisions)
        row["machine"] = machine
        if args.json:
            print(json.dumps(row))
        else:
            print(f"{row['dtype']:>8s} {row['n']:5d} {row['nu']:5.2f} {row['replicas']:5d} "
                  f"{row['collisions_total']:11d} {row['wall_seconds']:8.3f} "
                  f"{row['collisions_per_second']:10.3g} {row['compile_seconds']:9.2f} "
                  f"{row['reference_collisions_per_second']:10.3g} "
                  f"{row['speedup_vs_reference']:8.1f}")
        sys.stdout.flush()
    return 0
