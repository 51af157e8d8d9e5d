"""Free flights: the mean free path (Hunt 1997, Fig. 2) and the collision frequency.

A flight is the straight path of a disk between two of its collisions; flights
that began before the first collision of a disk are not counted.  At each
collision the two disks' flights close: their length is speed x duration.

* Device: ``flight_length`` (sum of closed flight lengths, d) and ``flights``
  (their number) per replica and chunk.
* Host: ``mean_free_path`` = lambda/d = sum length / number, per replica and
  per chunk; ``collision_frequency`` = 2 collisions / (N T) in sqrt(psi)/d
  (collisions per disk per unit time, with psi measured over the chunk).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .base import Observer

__all__ = ["Flights"]


@dataclasses.dataclass(frozen=True)
class Flights(Observer):
    name: str = "flights"
    float_fields: tuple = ("flight_length",)
    int_fields: tuple = ("flights",)
    targets: tuple = ("mean_free_path", "collision_frequency")

    def on_event(self, ctx, ev, acc, carry):
        lengths = jnp.where(ev.closed, ev.speed * ev.age, 0.0)
        acc["flight_length"] = acc["flight_length"] + lengths[0] + lengths[1]
        acc["flights"] = (acc["flights"] + ev.closed[0].astype(jnp.int32)
                          + ev.closed[1].astype(jnp.int32))
        return acc, carry

    def finish(self, ctx, carry, acc, F):
        return {}, {"flight_length": acc["flight_length"], "flights": acc["flights"]}

    @staticmethod
    def values(n_disks, psi, elapsed, collisions, flight_length, flights):
        with np.errstate(divide="ignore", invalid="ignore"):
            return {"mean_free_path": flight_length / flights,
                    "collision_frequency": 2.0 * collisions / (n_disks * elapsed) / np.sqrt(psi)}

    def measure(self, run, per_replica, per_chunk, curves):
        n = run.scene.n_disks
        t = run.totals
        per_replica.update(self.values(n, run.psi, t["elapsed"], t["collisions"],
                                       t["flight_length"], t["flights"]))
        s = run.series
        per_chunk.update(self.values(n, run.psi_chunks, s["elapsed"], s["collisions"],
                                     s["flight_length"], s["flights"]))
