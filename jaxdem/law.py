"""Collision laws: the velocity change of two disks in contact (elastic smooth disks first).

Contract
--------
A law is a frozen object with one elementwise method,

    collide(rx, ry, vx, vy, valid) -> (jx, jy, CollisionRecord)

* ``rx, ry``: the contact vector r = x_p - x_k of the image in contact, any
  shape S (a scalar for one replica, (R,) for the batched loop);
* ``vx, vy``: the two disks' velocities, shape (2,) + S, disk k first;
* ``valid``: shape S, whether the event is a real collision (zero impulse where not);
* returns the impulse J = (jx, jy), shape S, that disk k receives (p receives
  -J; with unit masses v_k += J, v_p -= J) in **float64** whatever the scene's
  dtype (the caller adds it to the float64 velocities and rounds once; in
  float32 the same update drifts the energy by +3.4e-10 per collision, in
  float64 rounded once it is a random walk of ~1e-11, N = 64, nu = 0.3), and a
  :class:`CollisionRecord` of what observers need, in the scene's dtype.

The impulse is one per pair rather than one velocity change per disk: the
caller applies it with a sign per disk, an elementwise broadcast XLA fuses
into every consumer (a stacked per-disk array made it split the collision
into five more kernels, measured).

Both layouts call the same method: the event loop gathers the pair, calls the
law, scatters the result.  ``conserves_energy`` (static) tells the drivers
whether the kinetic energy has to be tracked (dissipative laws) or may be
measured once per chunk.  Extra per-disk state (angular velocity, mass,
diameter) would be further (2,) + S arguments that only a law needing them
declares, so a scene without them carries none.

:class:`Elastic` -- equal smooth elastic disks (Hunt 1997).  With b = r . v,
v = v_p - v_k (b < 0 when approaching), momentum and energy conservation along
the line of centres give

    v_k' = v_k + (b / |r|^2) r,    v_p' = v_p - (b / |r|^2) r.

Using |r|^2 instead of the contact distance d^2 = 1 makes both conservation
laws exact for any r, even a contact found a few ulps off d.  The collisional
virial of the pair is r . (m dv_p) = -b |r|^2/|r|^2 = |b|.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["CollisionRecord", "Elastic", "ELASTIC"]


class CollisionRecord(NamedTuple):
    """What a collision hands to observers (shape S, the scene's dtype)."""

    b: jax.Array              # r . (v_p - v_k) before the collision (< 0)
    dist_sq: jax.Array        # |r|^2 at contact (1 up to round-off)
    energy_change: jax.Array | None = None   # kinetic energy gained (<= 0); None: 0 exactly


@dataclasses.dataclass(frozen=True)
class Elastic:
    """Equal smooth elastic disks: normal restitution 1, no friction, no rotation."""

    name: str = "elastic"
    conserves_energy: bool = True

    @staticmethod
    def collide(rx, ry, vx, vy, valid):
        wide = jnp.float64
        dtype = rx.dtype
        rx_w, ry_w = rx.astype(wide), ry.astype(wide)
        vx_w, vy_w = vx.astype(wide), vy.astype(wide)
        b_w = rx_w * (vx_w[1] - vx_w[0]) + ry_w * (vy_w[1] - vy_w[0])
        rr_w = rx_w * rx_w + ry_w * ry_w
        f = jnp.where(valid, b_w / rr_w, 0.0)
        jx, jy = f * rx_w, f * ry_w
        return jx, jy, CollisionRecord(b=b_w.astype(dtype), dist_sq=rr_w.astype(dtype))


#: The law of every scene so far.
ELASTIC = Elastic()
