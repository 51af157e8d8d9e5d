"""Stress: the pressure tensor, kinetic plus collisional, per component.

Only scenes with ``Scene.stress`` carry it.  For hard disks the momentum flux
through the cell over a time T is exact in event-driven form (the virial
theorem per component):

    P_ab A T = int_0^T sum_i m_i v_ia v_ib dt + sum_collisions r_a dp_b,

r = x_p - x_k the contact vector of the image in contact and dp the momentum
disk p receives (the law's -J).  The kinetic sum K_ab = sum_i m_i v_ia v_ib only
changes at collisions, so its integral is exact: the observer carries K per
replica, adds K dt at every event and every clock reset (a sampled chunk's
last stretch to its sample time included) and changes K by the pair's
m (v'_a v'_b - v_a v_b); the collisional sum adds r_a dp_b.  Its isotropic part
(P_xx + P_yy)/2 is the pressure of :mod:`jaxdem.observers.virial` exactly.

* Device: ``ChunkTally.stress_kinetic``, ``stress_collisional`` (4,) per replica:
  the integrals of xx, yy, xy, yx over the chunk.
* Host: ``stress_xx``, ``stress_yy``, ``stress_xy`` per replica in m psi/d^2
  (psi measured over the run), with per-chunk series for blocking; the summary
  key ``stress`` (``xx, yy, xy`` each ``{mean, sem, n}``, xy the symmetric part
  (P_xy + P_yx)/2; the normal stress difference ``n1 = xx - yy`` and
  ``antisymmetric`` = (P_xy - P_yx)/2, zero for smooth disks, the couple stress
  of rough ones).  The sign is that of a momentum flux: P_xx =
  P_yy = n m psi Z at rest, P_xy = -eta du_x/dy in a shear flow.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..layout import to_loop
from ..stats import mean_sem
from .base import Observer

__all__ = ["Stress", "COMPONENTS"]

#: Order of the components in the tallies: P_xy and P_yx differ for rough disks, whose
#: tangential impulses are not along r (the antisymmetric part exchanges angular momentum).
COMPONENTS = ("xx", "yy", "xy", "yx")


def _kinetic(vx, vy, mass, axis):
    """(4, ...) sum of m v_a v_b over ``axis`` (symmetric: xy = yx)."""
    xy = jnp.sum(mass * vx * vy, axis=axis)
    return jnp.stack([jnp.sum(mass * vx * vx, axis=axis), jnp.sum(mass * vy * vy, axis=axis),
                      xy, xy])


@dataclasses.dataclass(frozen=True)
class Stress(Observer):
    name: str = "stress"

    def init(self, ctx, state):
        nb = ctx.layout.batch_dims
        vx = to_loop(state.velocity[..., 0], nb)
        vy = to_loop(state.velocity[..., 1], nb)
        mass = 1.0 if state.inv_mass is None else 1.0 / to_loop(state.inv_mass, nb)
        zero = jnp.zeros((4,) + ctx.batch_shape, ctx.dtype)
        return {"kinetic": _kinetic(vx, vy, mass, 0), "kinetic_time": zero,
                "collisional": zero, "last": jnp.zeros(ctx.batch_shape, ctx.dtype)}

    def on_event(self, ctx, ev, acc, carry):
        dt = jnp.where(ev.active, ev.clock - carry["last"], 0.0)
        kinetic_time = carry["kinetic_time"] + carry["kinetic"] * dt[None]
        last = jnp.where(ev.active, ev.clock, carry["last"])
        mass = 1.0 if ev.old.inv_mass is None else 1.0 / ev.old.inv_mass
        change = (_kinetic(ev.new.vx, ev.new.vy, mass, 0)
                  - _kinetic(ev.old.vx, ev.old.vy, mass, 0))
        m_p = 1.0 if ev.old.inv_mass is None else mass[1]
        dpx = m_p * (ev.new.vx[1] - ev.old.vx[1])
        dpy = m_p * (ev.new.vy[1] - ev.old.vy[1])
        collisional = jnp.stack([ev.rx * dpx, ev.ry * dpy, ev.rx * dpy, ev.ry * dpx])
        valid = ev.valid[None]
        return acc, {"kinetic": carry["kinetic"] + jnp.where(valid, change, 0.0),
                     "kinetic_time": kinetic_time, "last": last,
                     "collisional": carry["collisional"] + jnp.where(valid, collisional, 0.0)}

    def on_rebase(self, ctx, carry, shift):
        dt = shift.clock - carry["last"]
        return dict(carry, kinetic_time=carry["kinetic_time"] + carry["kinetic"] * dt[None],
                    last=jnp.zeros_like(carry["last"]))

    def finish(self, ctx, carry, acc, F):
        move = lambda a: jnp.moveaxis(a, 0, -1)          # (4, *B) -> (*B, 4)
        return {}, {"stress_kinetic": move(carry["kinetic_time"]),
                    "stress_collisional": move(carry["collisional"])}

    @staticmethod
    def values(area, psi, elapsed, kinetic, collisional):
        """Per-replica (or per-chunk) P_ab in m psi/d^2 from the integrals (..., 3)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            p = (kinetic + collisional) / (area * elapsed * psi)[..., None]
        return {f"stress_{c}": p[..., i] for i, c in enumerate(COMPONENTS)}

    def measure(self, run, per_replica, per_chunk, curves):
        area = run.scene.box_length ** 2
        kin = np.stack([np.asarray(t.stress_kinetic, np.float64) for t in run.tallies])
        col = np.stack([np.asarray(t.stress_collisional, np.float64) for t in run.tallies])
        per_replica.update(self.values(area, run.psi, run.totals["elapsed"], kin.sum(0),
                                       col.sum(0)))
        per_chunk.update(self.values(area, run.psi_chunks, run.series["elapsed"], kin, col))

    def summary(self, result):
        healthy = result.healthy
        pr, pc = result.per_replica, result.per_chunk
        out = {c: mean_sem(pr[f"stress_{c}"], healthy, pc.get(f"stress_{c}"))
               for c in ("xx", "yy")}
        # xy: the symmetric part; the antisymmetric part is 0 for smooth disks
        half = lambda d, sign: 0.5 * (d["stress_xy"] + sign * d["stress_yx"])
        out["xy"] = mean_sem(half(pr, 1.0), healthy, half(pc, 1.0) if pc else None)
        out["antisymmetric"] = mean_sem(half(pr, -1.0), healthy)
        out["n1"] = mean_sem(pr["stress_xx"] - pr["stress_yy"], healthy)
        out["units"] = "m psi / d^2 (momentum flux: P_xx = P_yy = n m psi Z at rest)"
        return {"stress": out}
