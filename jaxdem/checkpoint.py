"""Checkpoints: a whole run -- ensemble state and every tally so far -- in one file.

Contract
--------
* :func:`save` writes one ``.npz`` file atomically (a temporary name in the same
  directory, fsynced, then renamed: :func:`jaxdem.outputs.atomic_write`), so a
  checkpoint on disk is always a complete one.  It holds ``meta`` (JSON: the
  scene, the run's settings, where it stands -- phase, units done, chunk size,
  chunks so far -- timing and provenance), every leaf of the batched
  :class:`~jaxdem.engine.EngineState`, the tallies of every measured chunk, the
  kinetic energies the driver measured, and the initial velocities (for the
  energy drift).  Arrays keep their dtypes exactly, so a resumed run continues
  bit for bit.
* :func:`load` reads it back as a :class:`Checkpoint`; :meth:`Checkpoint.state`
  and :meth:`Checkpoint.tallies` rebuild the pytrees on templates of the same
  structure (a freshly built initial state, a traced tally).
"""

from __future__ import annotations

import dataclasses
import io
import json

import jax
import numpy as np

from .outputs import OutputError, atomic_write

__all__ = ["FORMAT", "Checkpoint", "save", "load"]

#: Version of the checkpoint layout (a reader refuses other versions).
FORMAT = 1


def _leaves(prefix, tree):
    return {f"{prefix}{jax.tree_util.keystr(path)}": np.asarray(leaf)
            for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]}


def save(path, meta: dict, state, tallies, energies, velocities_initial):
    """Write a checkpoint of the run to ``path`` (atomically)."""
    arrays = {"meta": np.frombuffer(json.dumps(dict(meta, format=FORMAT)).encode(), np.uint8)}
    arrays.update(_leaves("state", state))
    for i, tally in enumerate(tallies):
        arrays.update(_leaves(f"tally{i}", tally))
    for i, energy in enumerate(energies):
        arrays[f"energy{i}"] = np.asarray(energy)
    arrays["velocities_initial"] = np.asarray(velocities_initial)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write(path, buffer.getvalue())


@dataclasses.dataclass
class Checkpoint:
    path: str
    meta: dict
    arrays: dict

    def _rebuild(self, prefix, template):
        paths, treedef = jax.tree_util.tree_flatten_with_path(template)
        leaves = []
        for key_path, leaf in paths:
            key = f"{prefix}{jax.tree_util.keystr(key_path)}"
            if key not in self.arrays:
                raise OutputError(f"resume: checkpoint {self.path!r} has no {key} (another "
                                  f"scene or version?)")
            value = self.arrays[key]
            if value.shape != np.shape(leaf) or value.dtype != np.dtype(leaf.dtype):
                raise OutputError(f"resume: checkpoint {self.path!r}: {key} is {value.dtype}"
                                  f"{value.shape}, the run needs {leaf.dtype}{np.shape(leaf)}")
            leaves.append(value)
        return jax.tree_util.tree_unflatten(treedef, leaves)

    def state(self, template):
        """The ensemble state, on ``template``'s structure (NumPy leaves)."""
        return self._rebuild("state", template)

    def tallies(self, template) -> list:
        """The measured chunks' tallies, each on ``template``'s structure."""
        return [self._rebuild(f"tally{i}", template) for i in range(self.meta["chunks_measured"])]

    def energies(self) -> list:
        return [self.arrays[f"energy{i}"] for i in range(self.meta["chunks_measured"])]

    def velocities_initial(self):
        return self.arrays["velocities_initial"]


def load(path) -> Checkpoint:
    """Read a checkpoint written by :func:`save`; OutputError (a ValueError) if it
    is missing, unreadable or of another format."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise OutputError(f"resume: cannot read checkpoint {path!r} ({exc})") from None
    try:
        meta = json.loads(arrays.pop("meta").tobytes().decode())
    except (KeyError, ValueError) as exc:
        raise OutputError(f"resume: {path!r} is not a jaxdem checkpoint ({exc})") from None
    if meta.get("format") != FORMAT:
        raise OutputError(f"resume: checkpoint {path!r} has format {meta.get('format')}, "
                          f"this jaxdem reads {FORMAT}")
    return Checkpoint(path=str(path), meta=meta, arrays=arrays)
