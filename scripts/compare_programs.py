#!/usr/bin/env python
"""Old commit against new: is the compiled program of each standard scene the same?

    python scripts/compare_programs.py --base cf35283            # this checkout vs cf35283

A timing table (``scripts/compare_commits.py``) has the host's run-to-run spread
(+-2 % pinned, more with other work on the machine).  Where a change is meant to
leave a scene's code alone, a stronger statement is that XLA compiles the same
program: this script compiles the batched chunk (8 replicas) and the one-replica
chunk of each scene at both commits, each in a fresh process, and compares the
optimized HLO text with source locations removed (file and function tables,
metadata, stack frame ids).  It prints one line per scene: ``same``, ``same*``
(only the instructions' numbers differ) or ``DIFF`` (and how many lines differ).
The base commit is checked out with ``git worktree`` into a temporary folder,
removed at the end.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: name -> Scene keyword arguments (the scenes of compare_commits.py and the granular ones)
SCENES = {
    "dynamics f64, N=64 nu=0.6": dict(n_disks=64, solid_fraction=0.6),
    "dynamics f32, N=64 nu=0.6": dict(n_disks=64, solid_fraction=0.6, dtype="float32"),
    "thermal, 1 channel, 4 slices": dict(n_disks=64, solid_fraction=0.3, bifo=(1.0,), slices=4),
    "diffusion": dict(n_disks=64, solid_fraction=0.3, diffusion=True, diffusion_lags=21),
    "restitution 0.9": dict(n_disks=64, solid_fraction=0.3, restitution=0.9),
    "stress": dict(n_disks=64, solid_fraction=0.3, stress=True),
    "rough, e = 0.9": dict(n_disks=64, solid_fraction=0.3, roughness=0.5, restitution=0.9),
    "sheared, e = 0.7": dict(n_disks=64, solid_fraction=0.5, shear_rate=1.0, restitution=0.7),
    "binary mixture": dict(n_disks=64, solid_fraction=0.5, diameters="binary:1,1.4,0.5"),
    "profiles": dict(n_disks=64, solid_fraction=0.3, profiles=8),
    "cells, N=1024 nu=0.6": dict(n_disks=1024, solid_fraction=0.6, neighbours="cells"),
    "rounds, N=2048 nu=0.6, K=32": dict(n_disks=2048, solid_fraction=0.6, neighbours="cells",
                                        parallel_events=32),
    "sheared cells, N=2048 e=0.9": dict(n_disks=2048, solid_fraction=0.3, neighbours="cells",
                                        shear_rate=0.45, restitution=0.9),
    "channel cells, N=1024 gravity": dict(n_disks=1024, solid_fraction=0.3, neighbours="cells",
                                          walls="flat", gravity=0.05),
    "flat walls, gravity 0.2": dict(n_disks=64, solid_fraction=0.3, walls="flat", gravity=0.2),
    "bumpy walls": dict(n_disks=64, solid_fraction=0.3, walls="bumpy"),
    "bumpy walls, gravity 0.05": dict(n_disks=64, solid_fraction=0.3, walls="bumpy",
                                      gravity=0.05),
}

_CHILD = r"""
import json, os, re, sys
os.environ["JAXDEM_AUTOCONFIG"] = "0"
sys.path.insert(0, sys.argv[1])
import jax, jaxdem as jd
from jaxdem.engine import compiler_options

def body(text):
    text = re.sub(r", metadata=\{[^}]*\}", "", text)
    lines = [l for l in text.splitlines()
             if not re.match(r'^\d+ "', l) and not re.match(r"^\d+ \{", l)]
    return re.sub(r"stack_frame_id=\d+", "", "\n".join(lines))

kw = json.loads(sys.argv[2])
scene = jd.Scene(**kw)
state, _ = jd.initial_ensemble(scene, 8, 0)
fn = jd.run_sampled(scene) if scene.sampled else jd.run_chunk(scene)
batched = jax.jit(jax.vmap(fn, in_axes=(0, None, None)), compiler_options=compiler_options())
one = jax.tree_util.tree_map(lambda x: x[0], state)
out = {"batched": body(batched.lower(state, 10, 1000).compile().as_text()),
       "one": body(jax.jit(fn).lower(one, 10, 1000).compile().as_text())}
json.dump(out, sys.stdout)
"""


def _programs(src, kw):
    import json

    env = dict(os.environ, JAXDEM_AUTOCONFIG="0")
    done = subprocess.run([sys.executable, "-c", _CHILD, src, json.dumps(kw)], env=env,
                          capture_output=True, text=True, check=True)
    return json.loads(done.stdout)


def _renumbered(lines):
    """The program with each instruction's number dropped (%select_n.592 -> %select_n):
    a change that only adds or removes trace-time constants renumbers the rest.  A
    weaker test than equality (two operands of one kind could swap), so it is
    reported apart, as ``same*``."""
    return [re.sub(r"(%[A-Za-z_]+)\.\d+", r"\1", line) for line in lines]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the old commit")
    ap.add_argument("--head", default=ROOT, help="the new commit or a folder (this checkout)")
    ap.add_argument("--scenes", default=None,
                    help="comma-separated parts of scene names to compare (default: all)")
    args = ap.parse_args(argv)
    wanted = None if args.scenes is None else [w.strip() for w in args.scenes.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        trees = {}
        for name, rev in (("old", args.base), ("new", args.head)):
            if os.path.isdir(rev):
                trees[name] = rev
                continue
            path = os.path.join(tmp, name)
            subprocess.run(["git", "-C", ROOT, "worktree", "add", "-q", "--detach", path, rev],
                           check=True)
            trees[name] = path
        try:
            print(f"# old = {args.base}, new = {args.head}")
            for scene, kw in SCENES.items():
                if wanted is not None and not any(w in scene for w in wanted):
                    continue
                old, new = _programs(trees["old"], kw), _programs(trees["new"], kw)
                for layout in ("batched", "one"):
                    a, b = old[layout].splitlines(), new[layout].splitlines()
                    if a == b:
                        print(f"same  {scene:34s} {layout:8s} ({len(a)} lines)")
                    elif _renumbered(a) == _renumbered(b):
                        print(f"same* {scene:34s} {layout:8s} ({len(a)} lines; only the "
                              f"instructions' numbers differ)")
                    else:
                        changed = sum(x != y for x, y in zip(a, b)) + abs(len(a) - len(b))
                        print(f"DIFF  {scene:34s} {layout:8s} ({changed} of {len(a)} lines)")
        finally:
            for name, path in trees.items():
                if path.startswith(tmp):
                    subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", path],
                                   check=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
