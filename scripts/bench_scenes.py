#!/usr/bin/env python
"""Cost of what a scene carries: collisions/s for dynamics only, + thermal channels
(1, 4, 16; with and without slices), + diffusion, + speed bins, + everything.

Same N, nu, replicas and run length for every variant; timed after compilation
(``EnsembleResult.wall_seconds``), best of ``--repeats`` runs.  Prints a markdown
table with the machine; ``--json`` prints one JSON object per variant.

    python scripts/bench_scenes.py                  # N = 64, nu = 0.3, 64 replicas
    python scripts/bench_scenes.py --n 256 --replicas 16
    python scripts/bench_scenes.py --channels       # the periodic box against channels
"""

from __future__ import annotations

import argparse
import json

import jaxdem as jd
from jaxdem.bench import machine_description
from jaxdem import simulate

BIFO16 = tuple(float(b) for b in (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100,
                                  200, 500, 1000))


def variants():
    return [
        ("dynamics only", {}),
        ("+ thermal, 1 channel", dict(bifo=(1.0,))),
        ("+ thermal, 4 channels", dict(bifo=(0.01, 0.1, 1.0, 10.0))),
        ("+ thermal, 16 channels", dict(bifo=BIFO16)),
        ("+ thermal, 16 channels, 10 slices", dict(bifo=BIFO16, slices=10)),
        ("+ diffusion", dict(diffusion=True)),
        ("+ speed bins", dict(speed_bins=12)),
        ("+ everything (16 channels, slices, diffusion, bins)",
         dict(bifo=BIFO16, slices=10, diffusion=True, speed_bins=12)),
    ]


def channel_variants():
    """The periodic box against channels between walls (the disk events' cost)."""
    return [
        ("periodic box", {}),
        ("flat elastic walls", dict(walls="flat")),
        ("inelastic disks, sliding walls (Couette)",
         dict(walls="moving:2", restitution=0.9, wall_restitution=0.9)),
        ("inelastic disks, periodic (same law)", dict(restitution=0.9)),
        ("flat walls + gravity 0.05", dict(walls="flat", gravity=0.05)),
        ("bumpy walls", dict(walls="bumpy")),
        ("bumpy walls + gravity 0.05 (quartic bump contacts)",
         dict(walls="bumpy", gravity=0.05)),
        ("vibrated floor + gravity 0.05, Gamma 4, e = 0.9",
         dict(walls="vibrated:0.5:0.1", gravity=0.05, restitution=0.9,
              restitution_threshold=0.02)),
        ("flat walls + gravity 0.05, e = 0.9 (same law, floor at rest)",
         dict(walls="flat", gravity=0.05, restitution=0.9, restitution_threshold=0.02)),
        ("flat walls + thermal walls, 4 channels",
         dict(walls="flat", bifo=(0.01, 0.1, 1.0, 10.0), wall_temperatures=(0.0, 1.0))),
        ("periodic + 4 channels", dict(bifo=(0.01, 0.1, 1.0, 10.0))),
    ]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=64)
    parser.add_argument("--nu", type=float, default=0.3)
    parser.add_argument("--replicas", type=int, default=64)
    parser.add_argument("--collisions", type=float, default=200.0)
    parser.add_argument("--dtype", default="float64")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--channels", action="store_true",
                        help="the periodic box against channels between walls")
    parser.add_argument("--only", default=None,
                        help="comma-separated substrings: run only the scenes whose name "
                             "has one (the first scene listed is still the reference)")
    args = parser.parse_args(argv)
    machine = machine_description()
    if not args.json:
        print(f"machine: {machine}; N = {args.n}, nu = {args.nu}, {args.replicas} replicas, "
              f"{args.collisions:g} collisions/particle, {args.dtype}, best of {args.repeats}\n")
        print("| scene | collisions/s | relative to dynamics only | compile s |")
        print("|---|---|---|---|")
    base = None
    scenes = channel_variants() if args.channels else variants()
    if args.only:
        wanted = [w.strip() for w in args.only.split(",")]
        scenes = scenes[:1] + [s for s in scenes[1:] if any(w in s[0] for w in wanted)]
    for name, extra in scenes:
        scene = jd.Scene(args.n, args.nu, dtype=args.dtype, **extra)
        best = compile_seconds = None
        for _ in range(args.repeats):
            r = simulate(scene, replicas=args.replicas, collisions_per_particle=args.collisions,
                         equilibrate=0.0 if not scene.thermal else 20.0, seed=0, progress=False)
            rate = r.collisions_total / r.measure_seconds
            if compile_seconds is None:
                compile_seconds = r.compile_seconds       # the first (cold) compilation
            if best is None or rate > best[0]:
                best = (rate, compile_seconds)
        base = base or best[0]
        row = {"scene": name, "collisions_per_second": best[0], "relative": best[0] / base,
               "compile_seconds": best[1], "n": args.n, "nu": args.nu, "replicas": args.replicas,
               "dtype": args.dtype, "machine": machine}
        if args.json:
            print(json.dumps(row))
        else:
            print(f"| {name} | {best[0]:.3g} | {best[0] / base:.2f} | {best[1]:.1f} |", flush=True)


if __name__ == "__main__":
    main()
