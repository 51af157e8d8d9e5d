#!/usr/bin/env python
"""Old commit against new, side by side in one run: collisions per second of the
standard scenes, each measured in a fresh process pinned to one core.

    python scripts/compare_commits.py --base c9c3215            # this checkout vs c9c3215
    python scripts/compare_commits.py --base HEAD~3 --head HEAD --repeats 5 --cpu 1

The base commit (and ``--head`` when it names a revision rather than a folder)
is checked out with ``git worktree`` into a temporary folder (removed at the
end), so edits to this checkout during the run do not change what is measured; each (scene, commit) pair runs ``--repeats`` times,
alternating between the two commits so that drifts of the host's load hit
both alike, and the best rate of each is reported with the ratio new/old.
Every run is ``jaxdem.simulate`` (the public API both commits share) after
compilation, timed over the measurement phase only (``measure_seconds``).

``--cli "ARGS"`` compares one command line instead, run as each commit's own
``jaxdem`` would run it (its defaults included, not pinned unless ``--cpu`` is
given), reading ``collisions_per_second`` from its ``--json`` output:

    python scripts/compare_commits.py --base c9c3215 --cpu -1 \
        --cli "simulate --n 64 --nu 0.6 --replicas 512 --collisions 300"
Speed is never asserted; the table is the result (README, performance).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: name -> (Scene keyword arguments, replicas, collisions per particle)
SCENES = {
    "dynamics f64, N=64 nu=0.6 R=256": (dict(n_disks=64, solid_fraction=0.6), 256, 400),
    "dynamics f32, N=64 nu=0.6 R=256": (dict(n_disks=64, solid_fraction=0.6, dtype="float32"),
                                        256, 600),
    "thermal 4 ch 10 slices, N=64 nu=0.3 R=256": (
        dict(n_disks=64, solid_fraction=0.3, bifo=(0.1, 1.0, 10.0), sigma=(float("inf"),),
             slices=10), 256, 150),
    "diffusion, N=64 nu=0.3 R=64": (dict(n_disks=64, solid_fraction=0.3, diffusion=True), 64, 300),
    "single replica, N=86 nu=0.68": (dict(n_disks=86, solid_fraction=0.68), 1, 6000),
    # the large sheared box on cells (the strips that move with the flow, 2026-12-24)
    "sheared cells, N=4096 nu=0.3 e=0.9 R=1": (
        dict(n_disks=4096, solid_fraction=0.3, restitution=0.9, shear_rate=0.45,
             neighbours="cells"), 1, 8),
}

RUN = """
import json, sys
import jaxdem as jd
kw, replicas, cpp = json.loads(sys.argv[1])
kw = {k: tuple(v) if isinstance(v, list) else v for k, v in kw.items()}
scene = jd.Scene(**kw)
jd.simulate(scene, replicas=replicas, collisions_per_particle=2.0, seed=1, progress=False)
r = jd.simulate(scene, replicas=replicas, collisions_per_particle=cpp, seed=0, progress=False)
print(json.dumps({"rate": r.collisions_total / r.measure_seconds,
                  "collisions": r.collisions_total, "seconds": r.measure_seconds}))
"""


def _run_cli(tree, cli, cpu):
    env = dict(os.environ, PYTHONPATH=tree)
    cmd = [sys.executable, "-m", "jaxdem.cli"] + cli.split() + ["--json"]
    if cpu is not None:
        cmd = ["taskset", "-c", str(cpu)] + cmd
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tempfile.gettempdir())
    if out.returncode:
        raise RuntimeError(out.stderr[-2000:])
    return {"rate": json.loads(out.stdout)["collisions_per_second"]}


def _run(tree, scene, cpu, env_extra):
    env = dict(os.environ, PYTHONPATH=tree, **env_extra)
    cmd = [sys.executable, "-c", RUN, json.dumps(scene)]
    if cpu is not None:
        cmd = ["taskset", "-c", str(cpu)] + cmd
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tempfile.gettempdir())
    if out.returncode:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the old commit (any git revision)")
    ap.add_argument("--head", default=ROOT,
                    help="the new tree: a folder (default: this checkout) or a git revision")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cpu", type=int, default=1, help="core to pin to (-1: no pinning)")
    ap.add_argument("--only", default=None, help="run only scenes whose name contains this")
    ap.add_argument("--cli", default=None, help="compare this jaxdem command line instead")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    cpu = None if args.cpu < 0 else args.cpu
    trees = []

    def checkout(rev):
        folder = tempfile.mkdtemp(prefix="jaxdem_tree_")
        subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", folder, rev],
                       check=True, capture_output=True)
        trees.append(folder)
        return folder

    def short(folder):
        return subprocess.run(["git", "-C", folder, "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True).stdout.strip()

    base_dir = checkout(args.base)
    sha = short(base_dir)
    head = args.head if os.path.isdir(args.head) else checkout(args.head)
    head_name = args.head if head == args.head else short(head)
    rows = []
    try:
        sys.path.insert(0, head)
        from jaxdem.bench import machine_description

        print(f"# machine: {machine_description()}; pinned to core {cpu}; best of "
              f"{args.repeats}; old = {sha}, new = {head_name}")
        print(f"{'scene':44s} {'old coll/s':>11s} {'new coll/s':>11s} {'new/old':>8s}")
        todo = {f"jaxdem {args.cli}": None} if args.cli else SCENES
        for name, scene in todo.items():
            if args.only and args.only not in name:
                continue
            best = {"old": 0.0, "new": 0.0}
            for _ in range(args.repeats):
                for which, tree in (("old", base_dir), ("new", head)):
                    rate = (_run_cli(tree, args.cli, cpu) if args.cli
                            else _run(tree, scene, cpu, {}))["rate"]
                    best[which] = max(best[which], rate)
            row = {"scene": name, "old": best["old"], "new": best["new"],
                   "ratio": best["new"] / best["old"], "base": sha, "head": head_name}
            rows.append(row)
            print(f"{name:44s} {row['old']:11.4g} {row['new']:11.4g} {row['ratio']:8.3f}")
            sys.stdout.flush()
    finally:
        for folder in trees:
            subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", folder],
                           capture_output=True)
    if args.json:
        print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
