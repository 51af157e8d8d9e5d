"""Sharded ensembles (jaxdem.sharding) give the same numbers as unsharded ones.

Two host CPU devices need ``XLA_FLAGS=--xla_force_host_platform_device_count=2``
before jax is imported, so the check runs in a subprocess.
"""

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import jaxdem as jd
from jaxdem import sharding
from jaxdem import Status
from jaxdem import initial_ensemble

SCRIPT = textwrap.dedent("""
    import json
    import jax
    import numpy as np
    import jaxdem as jd
    from jaxdem import engine, sharding
    from jaxdem import initial_ensemble

    def _batched(fn):  # the untuned jit(vmap(chunk)), to compare bitwise with tuned=False
        return jax.jit(jax.vmap(fn, in_axes=(0, None, None)))

    assert len(jax.devices()) == 2, jax.devices()
    mesh = sharding.replica_mesh()
    report = {}
    def compare(a, b):
        la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
        same = all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))
        close = all(np.allclose(np.asarray(x, np.float64), np.asarray(y, np.float64),
                                rtol=1e-9, atol=0, equal_nan=True) for x, y in zip(la, lb))
        return same, close

    for name, scene, replicas in (
            ("dynamics", jd.Scene(32, 0.5), 6),
            ("odd replica count", jd.Scene(32, 0.5), 5),
            ("thermal", jd.Scene(24, 0.3, bifo=(0.1, 2.0), slices=2), 4),
            ("float32", jd.Scene(32, 0.4, dtype="float32"), 4)):
        state, _ = initial_ensemble(scene, replicas, seed=3)
        plain = _batched(engine.run_chunk(scene))
        split = sharding.sharded(engine.run_chunk(scene), mesh, tuned=False)
        tuned = sharding.sharded(engine.run_chunk(scene), mesh) if name == "dynamics" else split
        a = b = c = state
        for _ in range(3):                 # chunks chained: the state stays sharded
            a, ta = plain(a, np.int32(150), np.int32(100000))
            b, tb = split(b, np.int32(150), np.int32(100000))
            c, tc = tuned(c, np.int32(150), np.int32(100000))
        same, _ = compare((a, ta), (b, tb))
        _, close = compare((a, ta), (c, tc))
        report[name] = dict(same=same, tuned_close=close,
                            devices=len(b.position.sharding.device_set),
                            collisions=int(np.sum(tb.collisions)))
    # the diffusion scene's sampled chunk (plain vmap per device)
    scene = jd.Scene(16, 0.3, diffusion=True, diffusion_lags=5, diffusion_origins=2)
    state, _ = initial_ensemble(scene, 4, seed=1)
    a = _batched(engine.run_sampled(scene))(state, np.int32(3), np.int32(10000))
    b = sharding.sharded(engine.run_sampled(scene), mesh, tuned=False)(
        state, np.int32(3), np.int32(10000))
    report["diffusion"] = dict(same=compare(a, b)[0], tuned_close=True, devices=2, collisions=1)
    try:
        sharding.shard_state(initial_ensemble(jd.Scene(16, 0.3), 5, seed=0)[0], mesh)
        report["uneven shard_state refused"] = dict(same=False, tuned_close=False, devices=2,
                                                    collisions=1)
    except ValueError:
        pass
    placed = sharding.shard_state(sharding.pad_replicas(initial_ensemble(
        jd.Scene(16, 0.3), 5, seed=0)[0], 6), mesh)
    report["shard_state"] = dict(same=len(placed.position.sharding.device_set) == 2,
                                 tuned_close=True, devices=2, collisions=1)
    print(json.dumps(report))
""")


def test_sharded_ensemble_equals_unsharded_on_two_devices():
    env = dict(os.environ)
    flags = env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env["XLA_FLAGS"] = flags.strip()
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    import json
    report = json.loads(out.stdout.strip().splitlines()[-1])
    for name, r in report.items():
        # bitwise with the same compiler options; to round-off with 512-bit vectors
        # (engine.compiler_options: a vectorized sum may add in another order)
        assert r["same"], f"{name}: sharded result differs from the unsharded one"
        assert r["tuned_close"], f"{name}: tuned sharded result differs beyond round-off"
        assert r["collisions"] > 0, name
    assert report["dynamics"]["devices"] == 2          # outputs stay split over both devices


def test_padding_helpers_on_one_device():
    assert sharding.padded_size(5, 2) == 6 and sharding.padded_size(6, 3) == 6
    with pytest.raises(ValueError):
        sharding.padded_size(0, 2)
    scene = jd.Scene(16, 0.3)
    state, _ = initial_ensemble(scene, 3, seed=0)
    padded = sharding.pad_replicas(state, 4)
    assert padded.position.shape[0] == 4
    assert list(np.asarray(padded.status)) == [Status.OK] * 3 + [Status.PADDING]
    assert Status.NAMES[Status.PADDING] == "padding"
    back = sharding.unpad(padded, 3)
    for x, y in zip(back, state):
        if x is not None:
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    mesh = sharding.replica_mesh()
    # one device: sharded() is the plain batched chunk, padding included
    out, tally = sharding.sharded(jd.run_chunk(scene), mesh)(state, np.int32(20), np.int32(5000))
    assert np.all(np.asarray(tally.collisions) == 20)
