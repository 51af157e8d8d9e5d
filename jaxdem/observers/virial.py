"""Collisional virial: the pressure (compressibility factor Z = PA/(N m psi)).

For hard disks the pressure is kinetic plus collisional (virial theorem):
PA = N m psi + (1/2T) sum_collisions r . (m dv), and for a collision along
the line of centres r . (m dv_p) = |b| (:mod:`jaxdem.law`), so

    Z = 1 + sum |b| / (2 T N psi).

* Device: ``virial`` = sum over collisions of |b| per replica and chunk (from
  the law's :class:`~jaxdem.law.CollisionRecord`).
* Host: ``pressure`` per replica and per chunk, with psi measured over the chunk.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .base import Observer

__all__ = ["Virial"]


@dataclasses.dataclass(frozen=True)
class Virial(Observer):
    name: str = "virial"
    float_fields: tuple = ("virial",)
    int_fields: tuple = ()
    targets: tuple = ("pressure",)

    def on_event(self, ctx, ev, acc, carry):
        acc["virial"] = acc["virial"] + jnp.where(ev.valid, jnp.abs(ev.record.b), 0.0)
        return acc, carry

    def finish(self, ctx, carry, acc, F):
        return {}, {"virial": acc["virial"]}

    @staticmethod
    def values(n_disks, psi, elapsed, virial):
        with np.errstate(divide="ignore", invalid="ignore"):
            return {"pressure": 1.0 + virial / (2.0 * elapsed * n_disks * psi)}

    def measure(self, run, per_replica, per_chunk, curves):
        n = run.scene.n_disks
        per_replica.update(self.values(n, run.psi, run.totals["elapsed"], run.totals["virial"]))
        per_chunk.update(self.values(n, run.psi_chunks, run.series["elapsed"],
                                     run.series["virial"]))
