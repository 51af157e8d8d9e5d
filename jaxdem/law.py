"""Collision laws: the velocity change of two disks in contact (elastic smooth disks first).

Contract
--------
A law is a frozen object with one elementwise method,

    collide(rx, ry, vx, vy, valid, params, age) -> (jx, jy, CollisionRecord)

* ``rx, ry``: the contact vector r = x_p - x_k of the image in contact, any
  shape S (a scalar for one replica, (R,) for the batched loop);
* ``vx, vy``: the two disks' velocities, shape (2,) + S, disk k first;
* ``valid``: shape S, whether the event is a real collision (zero impulse where not);
* ``params``: the law's traced per-replica numbers (:class:`LawParams`, shape S
  each; ``EngineState.law``), None for the elastic law;
* ``age``: (2,) + S, the time since each disk's previous collision (inf: none
  yet), only for a law that declares ``needs_age``;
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

__all__ = ["CollisionRecord", "LawParams", "Elastic", "ELASTIC", "Restitution", "law_for"]


class CollisionRecord(NamedTuple):
    """What a collision hands to observers (shape S, the scene's dtype)."""

    b: jax.Array              # r . (v_p - v_k) before the collision (< 0)
    dist_sq: jax.Array        # |r|^2 at contact (1 up to round-off)
    virial: jax.Array         # r . (impulse on p) = collisional virial of the pair (>= 0)
    energy_change: jax.Array | None = None   # kinetic energy gained (<= 0); None: 0 exactly


class LawParams(NamedTuple):
    """Traced per-replica numbers of a dissipative law (in the replica's own units)."""

    restitution: jax.Array    # normal restitution e
    threshold: jax.Array      # normal impact speed below which e = 1 (0: none)
    contact_time: jax.Array   # TC model: a disk that collided less than this ago is elastic


def _normal_kinematics(rx, ry, vx, vy):
    """The contact vector and the pair's b = r . (v_p - v_k) and |r|^2, in float64."""
    wide = jnp.float64
    rx_w, ry_w = rx.astype(wide), ry.astype(wide)
    vx_w, vy_w = vx.astype(wide), vy.astype(wide)
    b_w = rx_w * (vx_w[1] - vx_w[0]) + ry_w * (vy_w[1] - vy_w[0])
    return rx_w, ry_w, b_w, rx_w * rx_w + ry_w * ry_w


@dataclasses.dataclass(frozen=True)
class Elastic:
    """Equal smooth elastic disks: normal restitution 1, no friction, no rotation."""

    name: str = "elastic"
    conserves_energy: bool = True
    needs_age: bool = False

    @staticmethod
    def collide(rx, ry, vx, vy, valid, params=None, age=None):
        dtype = rx.dtype
        rx_w, ry_w, b_w, rr_w = _normal_kinematics(rx, ry, vx, vy)
        f = jnp.where(valid, b_w / rr_w, 0.0)
        jx, jy = f * rx_w, f * ry_w
        b = b_w.astype(dtype)
        return jx, jy, CollisionRecord(b=b, dist_sq=rr_w.astype(dtype), virial=jnp.abs(b))


#: The law of Hunt's elastic disks.
ELASTIC = Elastic()


@dataclasses.dataclass(frozen=True)
class Restitution:
    """Equal smooth disks with normal restitution e: the normal relative velocity
    v_n = (v_p - v_k) . n (n = r/|r|, v_n < 0 approaching) becomes -e v_n.

    Momentum conservation with equal masses gives the impulse on k
    J = (1 + e)/2 (b/|r|^2) r -- (1 + e)/2 times the elastic one -- and the kinetic
    energy lost is (1 - e^2)/4 v_n^2 = (1 - e^2)/4 b^2/|r|^2 (the reduced mass is
    1/2); the pair's collisional virial is r . (-J) = (1 + e)/2 |b|.

    Velocity-dependent forms (static flags; their numbers are traced in
    :class:`LawParams`): with ``threshold``, e = 1 where |v_n| < threshold
    (impact speeds that small are elastic, which stops inelastic collapse);
    with ``tc`` (the TC model of Luding & McNamara 1998), e = 1 where either
    disk collided less than ``contact_time`` ago.
    """

    threshold: bool = False
    tc: bool = False
    name: str = "restitution"
    conserves_energy: bool = False

    @property
    def needs_age(self) -> bool:
        return self.tc

    def collide(self, rx, ry, vx, vy, valid, params, age=None):
        wide = jnp.float64
        dtype = rx.dtype
        rx_w, ry_w, b_w, rr_w = _normal_kinematics(rx, ry, vx, vy)
        vn_sq = b_w * b_w / rr_w
        e = params.restitution.astype(wide)
        if self.threshold:
            threshold = params.threshold.astype(wide)
            e = jnp.where(vn_sq < threshold * threshold, 1.0, e)
        if self.tc:
            e = jnp.where(jnp.minimum(age[0], age[1]) < params.contact_time, 1.0, e)
        f = jnp.where(valid, 0.5 * (1.0 + e) * b_w / rr_w, 0.0)
        jx, jy = f * rx_w, f * ry_w
        b = b_w.astype(dtype)
        return jx, jy, CollisionRecord(
            b=b, dist_sq=rr_w.astype(dtype),
            virial=(0.5 * (1.0 + e) * jnp.abs(b_w)).astype(dtype),
            energy_change=jnp.where(valid, -0.25 * (1.0 - e * e) * vn_sq, 0.0))


def law_for(scene):
    """The law of a scene: elastic unless it is dissipative (``Scene.dissipative``)."""
    if not scene.dissipative:
        return ELASTIC
    return Restitution(threshold=scene.restitution_threshold is not None,
                       tc=scene.tc is not None)
