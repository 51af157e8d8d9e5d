"""Free-flight time against speed (Hunt 1997, Fig. 6).

Flights closed at collisions are binned by the disk's speed C over the flight,
in B bins of C/C_bar over [0, 3) (C_bar = (pi psi/2)^(1/2), eq. 8; the last
bin takes the overflow, and a NaN speed of a replica flagged at that event).
Per bin: the number of flights, the sum of their durations l/C and lengths l.

* Device: :class:`SpeedBins` (B,) per replica and chunk; the bin width (in the
  replica's own velocity unit) travels in ``EngineState.speed_bin_width``.
* Host: ``flight_time_ratio`` (R, B) = mean flight time in the bin over the
  mean flight time of all flights, (l/C)/(lambda/C_bar) (Fig. 6), and
  ``speed_bin_flights``; the summary key ``flight_time_by_speed``.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..stats import mean_sem
from .base import Observer

__all__ = ["SpeedBins", "SpeedBinsObserver", "bin_width"]

#: Upper edge of the binned range of C / C_bar.
SPEED_RANGE = 3.0


class SpeedBins(NamedTuple):
    """Completed free flights binned by speed (Hunt 1997, Fig. 6)."""

    flights: jax.Array   # (B,) int32 flights per speed bin (the last bin takes the overflow)
    time: jax.Array      # (B,) sum of flight durations l/C
    length: jax.Array    # (B,) sum of flight lengths l


def bin_width(bins: int, sqrt_psi):
    """Width of one bin in a replica's velocity unit: 3 C_bar / B, C_bar = (pi psi/2)^(1/2)."""
    return SPEED_RANGE * np.sqrt(np.pi / 2.0) * np.asarray(sqrt_psi) / bins


@dataclasses.dataclass(frozen=True)
class SpeedBinsObserver(Observer):
    bins: int = 1
    name: str = "speed_bins"

    def init(self, ctx, state):
        batch = ctx.batch_shape
        return {"width": state.speed_bin_width.astype(ctx.dtype)[None],
                "flights": jnp.zeros((1, self.bins) + batch, jnp.int32),
                "sums": jnp.zeros((2, self.bins) + batch, ctx.dtype)}

    def on_event(self, ctx, ev, acc, carry):
        scaled = ev.speed / carry["width"]
        index = jnp.maximum(jnp.where(scaled < self.bins, jnp.floor(scaled), self.bins - 1),
                            0).astype(jnp.int32)
        age = jnp.where(ev.closed, ev.age, 0.0)
        lay = ctx.layout
        carry = dict(carry,
                     flights=lay.scatter_add(carry["flights"], index,
                                             ev.closed.astype(jnp.int32)[None]),
                     sums=lay.scatter_add(carry["sums"], index, jnp.stack([age, age * ev.speed])))
        return acc, carry

    def finish(self, ctx, carry, acc, F):
        move = lambda x: jnp.moveaxis(x, 0, -1)      # (B, *batch) -> (*batch, B)
        return {}, {"speed_bins": SpeedBins(flights=move(carry["flights"][0]),
                                            time=move(carry["sums"][0]),
                                            length=move(carry["sums"][1]))}

    def measure(self, run, per_replica, per_chunk, curves):
        flights = sum(np.asarray(t.speed_bins.flights, np.float64) for t in run.tallies)
        times = sum(np.asarray(t.speed_bins.time, np.float64) for t in run.tallies)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_time = times.sum(axis=1) / flights.sum(axis=1)
            per_replica["flight_time_ratio"] = times / flights / mean_time[:, None]
        per_replica["speed_bin_flights"] = flights

    def summary(self, result):
        ratio = result.per_replica["flight_time_ratio"]
        counts = result.per_replica["speed_bin_flights"]
        width = SPEED_RANGE / self.bins
        entries = []
        for b in range(self.bins):
            last = b == self.bins - 1
            entries.append({"speed": None if last else (b + 0.5) * width,
                            "speed_range": [b * width, None if last else (b + 1) * width],
                            "time_ratio": mean_sem(ratio[:, b], result.healthy),
                            "flights": int(counts[result.healthy, b].sum())})
        return {"flight_time_by_speed": entries}
