"""Free flights: the mean free path (Hunt 1997, Fig. 2) and the collision frequency.

A flight is the straight path of a disk between two of its collisions; flights
that began before the first collision of a disk are not counted.  At each
collision the two disks' flights close: their length is speed x duration.

* Device: ``flight_length`` (sum of closed flight lengths, d) and ``flights``
  (their number) per replica and chunk.
* Host: ``mean_free_path`` = lambda/d = sum length / number, per replica and
  per chunk; ``collision_frequency`` = 2 collisions / (N T) in sqrt(psi)/d
  (collisions per disk per unit time, with psi measured over the chunk).

Under shear the path is that of the peculiar motion, int |c| dt, and the
peculiar velocity changes along a flight (c_x = A + B t, B = -gamma u_y):
:func:`peculiar_path` integrates it exactly.  (The lab speed would count the
streaming, and grows with the box.)  In a channel with gravity the flight is a
parabola, v_y = v0 - g t: the same integral with the roles of x and y swapped.
A channel's wall contacts end flights too (a flight runs between two contacts
of any kind).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .base import Observer

__all__ = ["Flights", "peculiar_path"]


def peculiar_path(u0, u1, c, tau):
    """int_0^tau sqrt(u(t)^2 + c^2) dt for u linear from u0 to u1 (c = |c_y| >= 0).

    Where u changes by less than 1 % of the speed the integrand is all but linear
    and Simpson's rule is exact to ~1e-10; elsewhere the antiderivative
    (u s + c^2 asinh(u/c))/2, s = sqrt(u^2 + c^2), over du/dt = (u1 - u0)/tau, whose
    difference then loses at most ~100 ulps."""
    s0, s1 = jnp.sqrt(u0 * u0 + c * c), jnp.sqrt(u1 * u1 + c * c)
    um = 0.5 * (u0 + u1)
    simpson = tau / 6.0 * (s0 + 4.0 * jnp.sqrt(um * um + c * c) + s1)
    du = u1 - u0
    smooth = jnp.abs(du) <= 1e-2 * jnp.minimum(s0, s1)
    safe_c = jnp.where(c > 0, c, 1.0)
    asinh = lambda u: jnp.where(c > 0, c * c * jnp.arcsinh(u / safe_c), 0.0)
    antiderivative = lambda u, s_: 0.5 * (u * s_ + asinh(u))
    closed = (antiderivative(u1, s1) - antiderivative(u0, s0)) * tau / jnp.where(
        smooth, 1.0, du)
    return jnp.where(smooth, simpson, closed)


@dataclasses.dataclass(frozen=True)
class Flights(Observer):
    name: str = "flights"
    lanes: bool = True
    float_fields: tuple = ("flight_length",)
    int_fields: tuple = ("flights",)
    targets: tuple = ("mean_free_path", "collision_frequency")

    def on_event(self, ctx, ev, acc, carry):
        if ctx.boundary.shears:
            gamma = ctx.geometry.shear_speed * ctx.geometry.inv_box
            age = jnp.where(ev.closed, ev.age, 0.0)
            start = ev.clock - age                     # both in the loop's clock
            a = ev.old.vx - gamma * (ev.old.y - 0.5 * ctx.geometry.box_length)
            b = -gamma * ev.old.vy
            path = peculiar_path(a + b * start, a + b * ev.clock, jnp.abs(ev.old.vy), age)
            lengths = jnp.where(ev.closed, path, 0.0)
        elif ctx.boundary.gravity:
            # a parabola: v_y = v0 - g t falls linearly along the flight, v_x stays
            accel = ctx.geometry.walls[3]
            age = jnp.where(ev.closed, ev.age, 0.0)
            start = ev.clock - age
            path = peculiar_path(ev.old.vy - accel * start, ev.old.vy - accel * ev.clock,
                                 jnp.abs(ev.old.vx), age)
            lengths = jnp.where(ev.closed, path, 0.0)
        else:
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
