"""Several processes (hosts) for one replica ensemble, with ``jax.distributed``.

Contract
--------
* :func:`initialize` (``jaxdem simulate --coordinator HOST:PORT
  --num-processes P --process-id I``; from Python, ``initialize()`` with no
  arguments takes JAX's cluster detection, e.g. SLURM, which the CLI does not
  use: it needs the three flags) starts ``jax.distributed`` before anything
  touches a JAX backend, with the gloo collectives on CPU (XLA:CPU has no other
  cross-process collectives).
* :func:`jaxdem.simulate` then splits the replica axis into P contiguous
  blocks (``replicas`` must be a multiple of P): every process draws the same
  ensemble from the seed, keeps its block, and runs it on its local devices
  with the chunk schedule of the whole ensemble on every device of every
  process (so the run is the one a single process with that many devices
  would make: the same numbers bit for bit).  Replicas never interact, so the
  processes exchange nothing until the run is over; then
  :func:`gather` concatenates the tallies, energies and final states of all
  blocks in process order (one collective per chunk series), and every
  process holds the whole result.  Only process 0 writes files (the CLI's
  ``summary.json``, ``replicas.csv``).
* Not with checkpoints, resume, trajectories, target_sem or cooling runs
  (their host state is per replica and per chunk; one-line errors).  Every
  process runs every chunk: a block whose replicas are all flagged keeps going
  (idle, cheap) instead of stopping alone, and a signal aborts the run rather
  than stopping it gracefully (the others could not be told).
* ``tests/test_distributed.py`` starts two processes on 127.0.0.1 with one CPU
  device each and checks the gathered summary against one process with two
  devices.
"""

from __future__ import annotations

import jax
import numpy as np

__all__ = ["initialize", "process_count", "process_index", "replica_block", "gather",
           "global_device_count"]


def initialize(coordinator=None, num_processes=None, process_id=None):
    """``jax.distributed.initialize`` with CPU collectives (gloo); arguments as JAX's
    (None: detected from the environment, e.g. SLURM).  Call before any JAX array."""
    given = [coordinator is not None, num_processes is not None, process_id is not None]
    if any(given) and not all(given):
        raise ValueError("distributed runs need --coordinator, --num-processes and "
                         "--process-id together (or none, for JAX's cluster detection)")
    if num_processes is not None:
        if int(num_processes) < 1:
            raise ValueError(f"num_processes must be >= 1, got {num_processes}")
        if not 0 <= int(process_id) < int(num_processes):
            raise ValueError(f"process_id must be in [0, {int(num_processes) - 1}], "
                             f"got {process_id}")
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                               process_id=process_id)


def process_count() -> int:
    return jax.process_count()


def process_index() -> int:
    return jax.process_index()


def global_device_count() -> int:
    """Devices of all processes (the plan of a distributed run counts them all)."""
    return len(jax.devices())


def replica_block(replicas: int) -> slice:
    """This process's contiguous block of the replica axis."""
    count = jax.process_count()
    if replicas % count:
        raise ValueError(f"replicas must be a multiple of the process count ({count}) in a "
                         f"distributed run, got {replicas}")
    size = replicas // count
    return slice(jax.process_index() * size, (jax.process_index() + 1) * size)


def gather(tree):
    """Concatenate every process's block of a pytree of (R_local, ...) arrays along
    the replica axis, in process order (host NumPy on every process)."""
    if jax.process_count() == 1:
        return tree
    from jax.experimental import multihost_utils

    gathered = multihost_utils.process_allgather(
        jax.tree_util.tree_map(np.asarray, tree), tiled=True)
    return jax.tree_util.tree_map(np.asarray, gathered)
