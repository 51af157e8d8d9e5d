"""Tracer: every disk's displacement since the measurement began, across the periodic box.

Only cooling scenes carry it (``Scene.cooling``): their time unit changes
between chunks (the velocities are renormalised), so the diffusion correlator's
fixed sample interval in time does not apply; the mean-square displacement is
taken instead at the end of every chunk, against the collisions per particle
tau (:func:`jaxdem.theory.msd_per_collision_cooling`).

* Device: ``EngineState.tracer`` = (image (N, 2) int32 periodic images crossed,
  origin (N, 2) positions where the measurement began); the images are advanced
  whenever the loop wraps positions (:func:`advance_images`, shared with the
  diffusion observer), so the displacement x + L image - origin is unwrapped.
  Renormalising velocities leaves positions and images alone.
* Tally: ``ChunkTally.msd``, the mean over disks of |x + L image - origin|^2 at
  the chunk's end, computed on the device (no per-chunk host transfer of
  positions); the driver records it in the cooling series (``msd``) and
  :func:`jaxdem.results.cooling_summary` fits its slope against tau.
  :func:`mean_square_displacement` is the same on the host, from a state.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..layout import from_loop, to_loop
from .base import Observer

__all__ = ["TracerState", "Tracer", "advance_images", "start_tracer",
           "mean_square_displacement"]


class TracerState(NamedTuple):
    image: jax.Array     # (N, 2) int32 periodic images crossed since the origin
    origin: jax.Array    # (N, 2) wrapped positions at the origin


def advance_images(image, shift):
    """Image counters (2, N, *B) after a clock reset that wrapped by ``shift``."""
    return image + jnp.stack([shift.sx, shift.sy]).astype(jnp.int32)


def start_tracer(state) -> TracerState:
    """The tracer of a (batched) state: origin here, no images crossed."""
    return TracerState(image=jnp.zeros(state.position.shape, jnp.int32),
                       origin=state.position)


def mean_square_displacement(state) -> np.ndarray:
    """(R,) mean over disks of |x + L image - origin|^2 of a batched state (host)."""
    t = state.tracer
    L = np.asarray(state.box_length, np.float64)[:, None, None]
    d = (np.asarray(state.position, np.float64) + L * np.asarray(t.image, np.float64)
         - np.asarray(t.origin, np.float64))
    return np.mean(np.sum(d**2, axis=-1), axis=-1)


@dataclasses.dataclass(frozen=True)
class Tracer(Observer):
    name: str = "tracer"

    def init(self, ctx, state):
        # the origin rides along untouched (the loop returns the whole tracer state)
        return {"image": to_loop(state.tracer.image, ctx.layout.batch_dims, (1, 0)),
                "origin": state.tracer.origin}

    def on_rebase(self, ctx, carry, shift):
        return dict(carry, image=advance_images(carry["image"], shift))

    def finish(self, ctx, carry, acc, F):
        nb = ctx.layout.batch_dims
        image = from_loop(carry["image"], nb, (1, 0))
        origin = to_loop(carry["origin"], nb, (1, 0)).astype(jnp.float64)     # (2, N, *B)
        L = ctx.geometry.box_length.astype(jnp.float64)
        dx = F.x.astype(jnp.float64) + L * carry["image"][0] - origin[0]
        dy = F.y.astype(jnp.float64) + L * carry["image"][1] - origin[1]
        msd = jnp.mean(dx * dx + dy * dy, axis=0)
        return {"tracer": TracerState(image=image, origin=carry["origin"])}, {"msd": msd}
