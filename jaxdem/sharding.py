"""Replica ensembles across devices: shard the replica axis of a batched state.

Replicas never interact, so an ensemble splits over devices with no
communication during a chunk: every device runs the batched chunk
(:func:`jaxdem.engine.run_chunk_batched`, via ``vmap`` of ``run_chunk``) on its
own slice of replicas, inside ``shard_map``, with its own ``while_loop`` (a
device whose replicas are done stops; nobody waits for the slowest device
until the chunk returns).  Results are identical to the unsharded ensemble:
each replica's computation does not depend on which device holds it or on its
neighbours (``tests/test_sharding.py`` checks it on two host devices).

Contract
--------
* ``replica_mesh(devices=None)``: a 1-D :class:`jax.sharding.Mesh` with axis
  ``"replicas"`` over ``devices`` (default: every local device).
* ``padded_size(replicas, n_devices)``: the smallest multiple of
  ``n_devices`` that holds ``replicas``.
* ``pad_replicas(state, size)`` appends filler replicas (copies of replica 0
  with ``Status.PADDING``): the engine never advances a non-OK replica, so a
  filler costs only its idle lanes and its tallies stay zero; every mean
  already excludes non-OK replicas.  ``unpad(tree, replicas)`` drops them.
* ``shard_state(state, mesh)`` places a batched state with its replica axis
  split over the mesh (``NamedSharding(mesh, P("replicas"))`` on every leaf).
* ``sharded(chunk_fn, mesh)`` is the sharded counterpart of
  ``jax.jit(jax.vmap(chunk_fn, in_axes=(0, None, None)))`` (what
  ``jaxdem.ensemble`` compiles, here with ``engine.compiler_options()``):
  same call ``(state, n, m) -> (state, tally)``
  for any replica count R.  If R is not a multiple of the device count the
  function pads inside the compiled call and returns only the R real
  replicas; for R a multiple the state and tallies come back sharded, so the
  next chunk starts where the data already are.

Host CPU devices: XLA exposes one CPU device unless asked for more *before*
the backend starts -- ``jax.config.update("jax_num_cpu_devices", D)`` (or
``XLA_FLAGS=--xla_force_host_platform_device_count=D``) as the very first
thing a program does with JAX.  On a machine with C cores, D = C devices
run C chunks in parallel (one thread each); ``jaxdem bench --devices D``
does this for you.

Several hosts (``jax.distributed``)
-----------------------------------
The tested path is :mod:`jaxdem.distributed` (``jaxdem simulate --coordinator
HOST:PORT --num-processes P --process-id I``): each process runs its block of
replicas on its own devices and the blocks are gathered once at the end.  The
recipe below (one global array over every process's devices) is the
alternative for very large ensembles; it is not tested here.
Run one process per host, and before anything else in each::

    import jax
    jax.distributed.initialize(coordinator_address="host0:1234",
                               num_processes=P, process_id=i)   # or auto-detected (SLURM, TPU)

``jax.devices()`` then lists every device of every process and
``replica_mesh(jax.devices())`` spans them all.  Each process builds only its
own replicas (seeds ``seed + offset`` so the streams differ), stacks them
into a local batched state and assembles the global array with
``jax.make_array_from_process_local_data(NamedSharding(mesh, P("replicas")),
local_leaf)`` leaf by leaf.  ``sharded(chunk_fn, mesh)`` then runs unchanged
(choose R a multiple of the global device count: padding inside the call
would move data between hosts).  Tallies are global arrays: each process
reads its addressable shards, or all of them with
``jax.experimental.multihost_utils.process_allgather(tally)`` before the
host-side sums.  Replicas never communicate, so the only cross-host traffic
is that final gather.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .engine import compiler_options
from .status import Status

__all__ = ["REPLICA_AXIS", "configure_host_devices", "device_request", "replica_mesh", "padded_size", "pad_replicas", "unpad",
           "shard_state", "sharded"]

#: Name of the mesh axis the replicas are split over.
REPLICA_AXIS = "replicas"


def configure_host_devices(devices):
    """The devices to split the replicas over (``None`` for one device).

    On a CPU host this asks for ``devices`` host devices, which only works
    before the JAX backend starts (the first JAX operation of the process).
    """
    if devices is None or devices == 1:
        return None
    if devices < 1:
        raise ValueError(f"devices must be >= 1, got {devices}")
    try:
        jax.config.update("jax_num_cpu_devices", int(devices))
    except RuntimeError:
        pass  # backend already up: use what it has, if enough
    available = jax.devices()
    if len(available) < devices:
        raise ValueError(
            f"devices = {devices} but JAX has {len(available)} device(s) and its backend has "
            f"already started; set XLA_FLAGS=--xla_force_host_platform_device_count={devices}")
    return available[:devices]


def device_request(devices):
    """A ``--devices`` value (None, or an int >= 0) checked for :func:`jaxdem.simulate`.

    ``import jaxdem`` already made one CPU host device per core
    (:mod:`jaxdem.config`); with that turned off (``JAXDEM_AUTOCONFIG=0``) host
    devices are requested here, which works while no array exists yet."""
    import os

    if devices is None:
        return None
    if devices < 0:
        raise ValueError(f"devices must be >= 0 (0: all local devices), got {devices}")
    if devices > 1 and os.environ.get("JAXDEM_AUTOCONFIG", "1") == "0":
        cores = os.cpu_count() or 1
        if devices > cores and jax.config.jax_platforms in (None, "", "cpu"):
            raise ValueError(f"devices = {devices} exceeds the {cores} CPU core(s) of this "
                             f"host (host devices beyond the cores only slow a run down)")
        configure_host_devices(devices)
    return devices


def replica_mesh(devices=None) -> Mesh:
    """1-D mesh over ``devices`` (default: all local devices) with axis ``"replicas"``."""
    devices = jax.local_devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("devices must not be empty")
    return Mesh(np.asarray(devices), (REPLICA_AXIS,))


def padded_size(replicas: int, n_devices: int) -> int:
    """Smallest multiple of ``n_devices`` >= ``replicas``."""
    if replicas < 1 or n_devices < 1:
        raise ValueError(f"replicas and n_devices must be >= 1, got {replicas}, {n_devices}")
    return -(-replicas // n_devices) * n_devices


def replicas_per_device(replicas: int, n_devices: int) -> int:
    """Replicas each of ``n_devices`` holds, filler included (``padded_size`` / devices):
    what ``Scene.lanes_for`` decides the layout by."""
    return padded_size(replicas, n_devices) // n_devices


def pad_replicas(state, size: int):
    """Batched ``state`` with filler replicas appended up to ``size`` (status PADDING)."""
    replicas = state.status.shape[0]
    if size < replicas:
        raise ValueError(f"size {size} is smaller than the {replicas} replicas")
    if size == replicas:
        return state
    pad = size - replicas
    state = jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]), state)
    return state._replace(status=state.status.at[replicas:].set(Status.PADDING))


def unpad(tree, replicas: int):
    """The first ``replicas`` entries of every leaf (drops filler replicas)."""
    return jax.tree_util.tree_map(lambda x: x[:replicas], tree)


def _replica_sharding(mesh: Mesh):
    return NamedSharding(mesh, PartitionSpec(REPLICA_AXIS))


def shard_state(state, mesh: Mesh):
    """``state`` placed with its leading (replica) axis split over ``mesh``.

    The replica count must be a multiple of the mesh size (see :func:`pad_replicas`).
    """
    replicas = state.status.shape[0]
    if replicas % mesh.size:
        raise ValueError(f"{replicas} replicas do not split over {mesh.size} devices: "
                         f"pad to {padded_size(replicas, mesh.size)} first (pad_replicas)")
    return jax.device_put(state, _replica_sharding(mesh))


@functools.lru_cache(maxsize=None)
def sharded(chunk_fn, mesh: Mesh, tuned: bool = True):
    """``jit`` of ``chunk_fn`` batched over replicas and split over ``mesh``.

    ``chunk_fn`` is ``run_chunk(scene)`` or ``run_sampled(scene)``: on each
    device it runs as ``jax.vmap(chunk_fn, in_axes=(0, None, None))`` (the
    batched fast path where the scene has one) on that device's replicas.
    ``tuned``: compile with :func:`jaxdem.engine.compiler_options`.
    """
    per_device = jax.vmap(chunk_fn, in_axes=(0, None, None))
    spec = PartitionSpec(REPLICA_AXIS)
    mapped = jax.shard_map(per_device, mesh=mesh, in_specs=(spec, PartitionSpec(), PartitionSpec()),
                           out_specs=spec, check_vma=False)

    def run(state, n, m):
        replicas = state.status.shape[0]
        size = padded_size(replicas, mesh.size)
        out = mapped(pad_replicas(state, size), n, m)
        return out if size == replicas else unpad(out, replicas)

    run.__name__ = getattr(chunk_fn, "__name__", "chunk") + "_sharded"
    return jax.jit(run, compiler_options=compiler_options() if tuned else None)
