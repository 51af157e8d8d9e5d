"""Cells against all pairs: collisions per second, ns per collision and events per
collision against N, both paths side by side in one run (``neighbours``).

    python scripts/bench_cells.py                       # the growth table, R = 1
    python scripts/bench_cells.py --ns 1024,4096 --replicas 16
    python scripts/bench_cells.py --skins 0.1,0.2,0.4 --ns 4096   # the skin sweep
    python scripts/bench_cells.py --c-code /tmp/edmd/mdhdd         # with the C code
    python scripts/bench_cells.py --shear-rate 0.5 --restitution 0.9 --nu 0.3  # sheared
    python scripts/bench_cells.py --ns 16384,65536 --paths cells --parallel-events 16,32,64
    python scripts/bench_cells.py --ns 65536 --paths cells --parallel-events 32 --bifo 1.0

The ``cells`` path takes one event per loop iteration (``parallel_events=0``) at
every N, so that it stays the baseline of the rounds; ``--parallel-events K1,K2`` adds
cells in rounds of K parallel events (``jaxdem.rounds``; the same collisions) with
their events per round, and ``--parallel-events auto`` the Scene's default (rounds of
``Scene.rounds_lanes`` lanes for one large replica, none for a batch).

``--c-code BINARY`` runs an external event-driven C code beside each N in the same
run: the 2D hard-disk program of the l09rin/EDMD repository (``Cylinder2D/
harddisks.c``, built outside this repository with ``gcc -Ofast -march=native
harddisks.c -lm``; none of its code is in jaxdem), monodisperse, from a hexagonal
lattice at the same nu, pinned to the same core as this process.  Its rate is the
difference of two runs of different simulated time (its start-up and melting
cancel).

Timed after compile (the first call of each case compiles and warms up); one
process, the devices of this machine's default configuration unless
``--devices``.  Prints a table with the machine and settings; never asserts.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import tempfile
import time

import jax
import numpy as np

import jaxdem as jd
from jaxdem.bench import machine_description


def rate(scene, replicas, collisions_per_particle, devices):
    """(collisions/s, events per collision, state bytes per replica, seconds) of one
    timed run after a warm-up run of the same shapes."""
    jd.simulate(scene, replicas=replicas, collisions_per_particle=0.5, equilibrate=0.0, seed=1,
                progress=False, devices=devices)
    t0 = time.perf_counter()
    result = jd.simulate(scene, replicas=replicas, collisions_per_particle=collisions_per_particle,
                         equilibrate=0.0, seed=0, progress=False, devices=devices)
    wall = time.perf_counter() - t0
    # events per collision over one more chunk of N collisions per replica
    m = scene.n_disks
    _, tally = jd.batched(jd.run_chunk(scene), devices)(result.final_state, np.int32(m),
                                                        np.int32(jd.event_budget(m, scene)))
    events = float(np.sum(np.asarray(tally.events))) / float(np.sum(np.asarray(tally.collisions)))
    state_bytes = sum(x.nbytes for x in jax.tree_util.tree_leaves(result.final_state)) / replicas
    per_round = (float("nan") if tally.rounds is None else
                 float(np.sum(np.asarray(tally.events))) / float(np.sum(np.asarray(tally.rounds))))
    return result.collisions_total / result.measure_seconds, events, state_bytes, wall, per_round


def c_code_rate(binary, n, nu, seconds=3.0):
    """Collisions per second of the C code at N, nu: runs of simulated time T and
    6 T, with T sized to take about ``seconds``; (rate, or nan if it failed)."""
    def run(sim_time, folder):
        path = os.path.join(folder, f"in_{n}_{sim_time:g}.dat")
        with open(path, "w") as f:
            f.write(f"N_particles {n}\narea_fraction {nu}\ninitial_configuration hexagonal\n"
                    f"size_ratio 1.0\nlarge_spheres_fraction 1.0\ntime {sim_time:g}\n"
                    f"snapshots 100000\nwrite_interval {sim_time / 4:g}\nseed 1\n")
        cpu = sorted(os.sched_getaffinity(0))[0]
        t0 = time.perf_counter()
        done = subprocess.run(["taskset", "-c", str(cpu), os.path.abspath(binary), path],
                              cwd=folder, capture_output=True, text=True, timeout=900)
        wall = time.perf_counter() - t0
        counts = re.findall(r"Collisions: (\d+)", done.stdout)
        return wall, (int(counts[-1]) if counts else -1)

    with tempfile.TemporaryDirectory() as folder:
        # ~1.8e6 collisions/s and ~ 2.5 n collisions per unit time at nu = 0.6
        sim_time = max(1.0, seconds * 1.8e6 / (6.0 * 2.5 * n))
        w1, c1 = run(sim_time, folder)
        w2, c2 = run(6.0 * sim_time, folder)
    if c1 < 0 or c2 <= c1 or w2 <= w1:
        return float("nan")
    return (c2 - c1) / (w2 - w1)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ns", default="256,1024,4096,16384")
    parser.add_argument("--nu", type=float, default=0.6)
    parser.add_argument("--replicas", type=int, default=1)
    parser.add_argument("--collisions", type=float, default=None,
                        help="collisions per particle (default: ~2e5 collisions per case)")
    parser.add_argument("--skins", default=None, help="comma-separated skins (cells only)")
    parser.add_argument("--paths", default="all-pairs,cells")
    parser.add_argument("--devices", type=int, default=None)
    parser.add_argument("--shear-rate", type=float, default=0.0,
                        help="Lees-Edwards shear (sqrt(psi_0)/d); give --restitution < 1")
    parser.add_argument("--restitution", type=float, default=1.0)
    parser.add_argument("--bifo", default="",
                        help="comma-separated Biot-Fourier numbers: Hunt's thermal channels")
    parser.add_argument("--walls", default="none", help="a channel: flat, bumpy, moving:U, ...")
    parser.add_argument("--gravity", type=float, default=0.0)
    parser.add_argument("--diffusion", action="store_true",
                        help="self-diffusion (sample intervals: MSD and VACF)")
    parser.add_argument("--parallel-events", default="",
                        help="comma-separated lanes K (or auto): also cells in rounds of K "
                             "parallel events")
    parser.add_argument("--c-code", default=None, metavar="BINARY",
                        help="an EDMD hard-disk binary to run beside each N (see above)")
    args = parser.parse_args(argv)
    ns = [int(v) for v in args.ns.split(",")]
    skins = [float(v) for v in args.skins.split(",")] if args.skins else [None]
    paths = args.paths.split(",")
    devices = jd.driver.resolve_devices(args.devices, args.replicas)
    print(f"# machine: {machine_description()}")
    drive = dict(shear_rate=args.shear_rate, restitution=args.restitution,
                 bifo=tuple(float(v) for v in args.bifo.split(",") if v),
                 diffusion=args.diffusion, walls=args.walls, gravity=args.gravity)
    print(f"# nu = {args.nu}, shear rate {args.shear_rate}, e = {args.restitution}, "
          f"thermal channels BiFo = {drive['bifo'] or 'none'}, diffusion {args.diffusion}, "
          f"walls {args.walls}, gravity {args.gravity}, "
          f"R = {args.replicas}, float64, devices = "
          f"{len(devices) if devices else 1}; timed after a warm-up run")
    print(f"{'N':>6s} {'path':>9s} {'skin':>5s} {'grid':>10s} {'coll/s':>10s} {'ns/coll':>8s} "
          f"{'ev/coll':>7s} {'B/replica':>10s} {'ev/round':>8s}")
    lanes = [v.strip() for v in args.parallel_events.split(",") if v.strip()]
    paths = paths + [f"rounds:{k}" for k in lanes]
    default_skin = jd.cells.SKIN
    for n in ns:
        cpp = args.collisions if args.collisions is not None else max(
            2.0, 4e5 / (n * args.replicas))
        if args.c_code:
            r = c_code_rate(args.c_code, n, args.nu)
            print(f"{n:6d} {'C (EDMD)':>9s} {'-':>5s} {'-':>10s} {r:10.3g} {1e9 / r:8.0f} "
                  f"{'-':>7s} {'-':>10s}", flush=True)
        for path in paths:
            for skin in (skins if path == "cells" else [None]):
                if skin is not None:
                    jd.cells.SKIN = skin
                if path.startswith("rounds:"):
                    k = path.split(":")[1]
                    scene = jd.Scene(n, args.nu, neighbours="cells",
                                     parallel_events=k if k == "auto" else int(k), **drive)
                else:   # one event per loop iteration: the baseline of the rounds
                    scene = jd.Scene(n, args.nu, neighbours=path, parallel_events=0,
                                     **drive)
                grid = scene.cell_grid
                r, ev, nbytes, _, per_round = rate(scene, args.replicas, cpp, devices)
                label = "-" if grid is None else f"{grid.per_side}^2x{grid.capacity}"
                used = jd.cells.skin_for(args.nu)
                print(f"{n:6d} {path:>9s} {'-' if grid is None else format(used, '5.2f'):>5s} "
                      f"{label:>10s} {r:10.3g} {1e9 / r:8.0f} {ev:7.3f} {nbytes:10.3g} "
                      f"{format(per_round, '8.1f') if per_round == per_round else '-':>8s}",
                      flush=True)          # (NaN: no rounds, one event per iteration)
                jd.cells.SKIN = default_skin


if __name__ == "__main__":
    main()
