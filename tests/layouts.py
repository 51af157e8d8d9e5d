"""Test helper: one chunk of a scene's replicas in both layouts (batched, and each
replica alone), for the tests that check the two agree."""

import jax

import jaxdem as jd
from jaxdem import initial_ensemble


def batched_and_one_by_one(scene, replicas, collisions, seed=2, max_events=100_000):
    """One chunk of ``replicas`` replicas batched, and each replica's chunk alone:
    (batched state, batched tally, [(state, tally) of each replica])."""
    state, _ = initial_ensemble(scene, replicas, seed=seed)
    batched, tb = jax.jit(jax.vmap(jd.run_chunk(scene), in_axes=(0, None, None)))(
        state, collisions, max_events)
    chunk = jax.jit(jd.run_chunk(scene))
    ones = [chunk(jax.tree_util.tree_map(lambda x: x[r], state), collisions, max_events)
            for r in range(replicas)]
    return batched, tb, ones
