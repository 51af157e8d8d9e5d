"""Data movement for the event loop: one replica, or R replicas on (field, N, R) arrays.

Contract
--------
The event loop (:mod:`jaxdem.engine`) is written once, on arrays whose
leading axes are (field, disk) and whose trailing axes are the batch shape B:
B = () for one replica, B = (R,) for the batched loop that ``vmap``
dispatches to.  Everything elementwise broadcasts the same way in both; the
only operations that differ are here, and they hold no physics:

* :meth:`Layout.index` / :meth:`Layout.gather` / :meth:`Layout.scatter`:
  read or write the entries of M disks per replica, ``a`` (C, N, *B) at
  ``disks`` (M, *B) -> (C, M, *B);
* :meth:`Layout.scatter_add`: add (C, M, *B) values into (C, G, *B) bins
  (dropping out-of-range indices);
* :meth:`Layout.write_slot`: write (2, N, *B) into slot ``slot`` (*B) of an
  (O, 2, N, *B) ring buffer (out of range: no write);
* :func:`to_loop` / :func:`from_loop`: move the batch axes of a public
  pytree leaf (leading, as ``vmap`` batches them) to the end, and back;
* :func:`tile_shape`, :func:`run_in_tiles`: split a large ensemble into
  tiles of about ``TILE_ELEMENTS / N`` replicas that stay in cache, padded
  with ``Status.PADDING`` replicas that never move.

Why (field, N, R): every row operation and every reduction over particles is
then a vector operation over the replica axis (replicas minor); measured
1.46e6 against 8.8e5 collisions/s for ``vmap`` of the same loop written
(N, 2) (N = 64, nu = 0.6, 64 replicas, one core).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .status import Status

__all__ = ["DiskRows", "rows", "disk_fields", "CORE_FIELDS", "Layout", "SINGLE", "BATCHED",
           "to_loop", "from_loop", "tile_shape", "run_in_tiles",
           "TILE_ELEMENTS"]

#: N x R elements per array of one tile of replicas (128 KiB in float64; measured
#: best or level at N = 64 .. 1024 on a 2 MiB-L2 core; 32 768 and 65 536 drop to
#: 0.85x and 0.71x: cache).
TILE_ELEMENTS = 16384

_PROMISE = jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS
_DROP = jax.lax.GatherScatterMode.FILL_OR_DROP
# (C, N, R) at (disk, replica) index pairs (M, R, 2) -> (C, M, R), and back
_GATHER_FIELDS = jax.lax.GatherDimensionNumbers(
    offset_dims=(0,), collapsed_slice_dims=(1, 2), start_index_map=(1, 2))
_SCATTER_FIELDS = jax.lax.ScatterDimensionNumbers(
    update_window_dims=(0,), inserted_window_dims=(1, 2), scatter_dims_to_operand_dims=(1, 2))
# (N, R) at index pairs (M, R, 2) <- (M, R)
_SCATTER_ONE = jax.lax.ScatterDimensionNumbers(
    update_window_dims=(), inserted_window_dims=(0, 1), scatter_dims_to_operand_dims=(0, 1))
# (O, 2, N, R) at (slot, replica) pairs (R, 2) <- (R, 2, N)
_SCATTER_SLOT = jax.lax.ScatterDimensionNumbers(
    update_window_dims=(1, 2), inserted_window_dims=(0, 3), scatter_dims_to_operand_dims=(0, 3))


class DiskRows(NamedTuple):
    """Named rows of the loop's per-disk float array F (C, N, *B) (or of the pair's
    gathered (C, 2, *B)).  Positions are kept as their extrapolation to the last
    clock reset, x0 = x(t) - v t, so nobody is moved per event.  The last three
    rows exist only in scenes that need them (rough disks; disks of their own
    sizes), in that order."""

    x: jax.Array
    y: jax.Array
    vx: jax.Array
    vy: jax.Array
    flight_start: jax.Array     # time of the disk's last collision (-inf: none yet)
    spin: jax.Array | None = None       # angular velocity (rough disks)
    radius: jax.Array | None = None     # d/2 (sized disks)
    inv_mass: jax.Array | None = None   # 1/m (sized disks)


#: The rows every scene has.
CORE_FIELDS = DiskRows._fields[:5]


def disk_fields(rotates: bool = False, sized: bool = False) -> tuple:
    """The names of F's rows in a scene with rotation and/or per-disk sizes."""
    return CORE_FIELDS + (("spin",) if rotates else ()) + (("radius", "inv_mass") if sized else ())


def rows(F, fields=CORE_FIELDS) -> DiskRows:
    """The :class:`DiskRows` view of a stacked (C, ...) array with rows ``fields``."""
    return DiskRows(**{name: F[i] for i, name in enumerate(fields)})


@dataclasses.dataclass(frozen=True)
class Layout:
    """How per-disk entries are read and written; ``batched``: trailing replica axis."""

    batched: bool

    @property
    def batch_dims(self) -> int:
        return 1 if self.batched else 0

    def index(self, disks):
        """An index for :meth:`gather` / :meth:`scatter` from ``disks`` (M, *B)."""
        if not self.batched:
            return disks
        cols = jax.lax.broadcasted_iota(jnp.int32, disks.shape, disks.ndim - 1)
        return jnp.stack([disks, cols], axis=-1)

    def gather(self, a, at):
        """``a`` (C, N, *B) at the disks of ``at`` -> (C, M, *B)."""
        if not self.batched:
            return a[:, at]
        return jax.lax.gather(a, at, _GATHER_FIELDS, (a.shape[0], 1, 1), mode=_PROMISE)

    def gather_one(self, a, at):
        """``a`` (N, *B) at the disks of ``at`` -> (M, *B)."""
        return self.gather(a[None], at)[0]

    def scatter(self, a, at, values):
        """``a`` (C, N, *B) with the disks of ``at`` set to ``values`` (C, M, *B)."""
        if not self.batched:
            return a.at[:, at].set(values)
        return jax.lax.scatter(a, at, values, _SCATTER_FIELDS, mode=_PROMISE)

    def scatter_one(self, a, at, values):
        """``a`` (N, *B) with the disks of ``at`` set to ``values`` (M, *B)."""
        if not self.batched:
            return a.at[at].set(values)
        return jax.lax.scatter(a, at, values, _SCATTER_ONE, mode=_PROMISE)

    def scatter_add(self, a, index, values):
        """``a`` (C, G, *B) plus ``values`` (C, M, *B) at bins ``index`` (M, *B)
        (out-of-range bins dropped)."""
        if not self.batched:
            return a.at[:, index].add(values, mode="drop")
        return jax.lax.scatter_add(a, self.index(index), values, _SCATTER_FIELDS, mode=_DROP)

    def write_slot(self, buffer, slot, value):
        """``buffer`` (O, 2, N, *B) with slot ``slot`` (*B) set to ``value`` (2, N, *B);
        a slot >= O writes nothing."""
        if not self.batched:
            return buffer.at[slot].set(value, mode="drop")
        cols = jnp.arange(slot.shape[0], dtype=jnp.int32)
        at = jnp.stack([slot, cols], axis=-1)
        return jax.lax.scatter(buffer, at, jnp.transpose(value, (2, 0, 1)), _SCATTER_SLOT,
                               mode=_DROP)


SINGLE = Layout(batched=False)
BATCHED = Layout(batched=True)


def to_loop(x, batch_dims: int, rest=None):
    """A public leaf (*B, *S) -> (*S', *B): the batch axes moved to the end and the
    remaining axes permuted by ``rest`` (a tuple over S; default unchanged)."""
    s = x.ndim - batch_dims
    rest = tuple(range(s)) if rest is None else tuple(rest)
    return jnp.transpose(x, tuple(batch_dims + a for a in rest) + tuple(range(batch_dims)))


def from_loop(x, batch_dims: int, rest=None):
    """Inverse of :func:`to_loop` with the same ``rest``."""
    s = x.ndim - batch_dims
    rest = tuple(range(s)) if rest is None else tuple(rest)
    forward = tuple(batch_dims + a for a in rest) + tuple(range(batch_dims))
    inverse = [0] * x.ndim
    for position, axis in enumerate(forward):
        inverse[axis] = position
    return jnp.transpose(x, tuple(inverse))


def tile_shape(replicas: int, n_disks: int):
    """(tiles, replicas per tile): tiles of about TILE_ELEMENTS / N replicas."""
    target = max(16, TILE_ELEMENTS // n_disks)
    tiles = max(1, -(-replicas // target))
    return tiles, -(-replicas // tiles)


def run_in_tiles(fn, state, *per_replica):
    """``fn(state, *per_replica)`` over tiles of replicas, one tile after the other.

    ``state`` is a batched pytree with a ``status`` leaf; ``per_replica`` are
    (R,) arrays.  Padding replicas (copies of replica 0 flagged PADDING) fill the
    last tile and are dropped from the result."""
    replicas, n_disks = state.event_time.shape
    tiles, size = tile_shape(replicas, n_disks)
    if tiles == 1:
        return fn(state, *per_replica)
    pad = tiles * size - replicas
    args = (state,) + tuple(per_replica)
    if pad:
        args = jax.tree_util.tree_map(
            lambda x: jnp.concatenate([x, jnp.repeat(x[:1], pad, axis=0)]), args)
        args = (args[0]._replace(status=args[0].status.at[replicas:].set(Status.PADDING)),) \
            + args[1:]
    args = jax.tree_util.tree_map(lambda x: x.reshape((tiles, size) + x.shape[1:]), args)
    out = jax.lax.map(lambda a: fn(*a), args)
    return jax.tree_util.tree_map(lambda x: x.reshape((tiles * size,) + x.shape[2:])[:replicas],
                                  out)
