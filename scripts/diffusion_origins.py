#!/usr/bin/env python
"""How many time origins the diffusion correlator should keep: error against run time.

The correlator's cost per sample is O x N (it reads every stored origin), and
in an ensemble that buffer, not the dynamics, dominates a diffusion scene.
More origins only help while they are statistically independent: at the MSD
fit window's lags (10-40 t_c) origins a few collision times apart see nearly
the same displacements.  This script runs the *same trajectories* (same seed,
so the dynamics are identical and only the estimator changes) with
``diffusion_origins`` = O for several O, and prints, per O, the wall time, the
standard errors over replicas of D_xx (MSD slope) and of the Green-Kubo D, and
the efficiency 1 / (relative sem^2 x wall seconds) (higher is better; a run
twice as long halves sem^2, so this is the figure of merit at fixed accuracy).

    python scripts/diffusion_origins.py                       # N = 64, nu = 0.3, 64 replicas
    python scripts/diffusion_origins.py --nu 0.6 --collisions 2000

The sem of a sem over R replicas is itself uncertain by ~1/sqrt(2 (R - 1))
(9 % at R = 64); it is printed so that differences smaller than it are read
as none.
"""

from __future__ import annotations

import argparse
import math

import jaxdem as jd
from jaxdem.bench import machine_description
from jaxdem import simulate


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=64)
    parser.add_argument("--nu", type=float, default=0.3)
    parser.add_argument("--replicas", type=int, default=64)
    parser.add_argument("--collisions", type=float, default=1000.0)
    parser.add_argument("--origins", default="80,40,20,10,5")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args(argv)
    print(f"machine: {machine_description()}; N = {args.n}, nu = {args.nu}, "
          f"{args.replicas} replicas, {args.collisions:g} collisions/particle measured, "
          f"same seed for every row; sem of a sem ~ {1 / math.sqrt(2 * (args.replicas - 1)):.0%}\n")
    print("| origins O | wall s | D_xx | sem/D | D_GK | sem/D | eff. MSD | eff. GK |")
    print("|---|---|---|---|---|---|---|---|")
    for origins in (int(o) for o in args.origins.split(",")):
        scene = jd.Scene(args.n, args.nu, diffusion=True, diffusion_origins=origins)
        res = simulate(scene, replicas=args.replicas, collisions_per_particle=args.collisions,
                       seed=args.seed)
        d = res.summary()["diffusion"]
        wall = res.wall_seconds
        rel = {k: d[k]["sem"] / d[k]["mean"] for k in ("xx", "green_kubo")}
        print(f"| {origins} | {wall:.1f} | {d['xx']['mean']:.4f} | {rel['xx']:.4f} | "
              f"{d['green_kubo']['mean']:.4f} | {rel['green_kubo']:.4f} | "
              f"{1 / (rel['xx'] ** 2 * wall):.0f} | {1 / (rel['green_kubo'] ** 2 * wall):.0f} |",
              flush=True)


if __name__ == "__main__":
    main()
