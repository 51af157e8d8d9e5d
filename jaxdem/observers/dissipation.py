"""Dissipation: the kinetic energy of a gas whose collisions lose energy, and collapse.

Only scenes whose kinetic energy changes carry it (``Scene.tracks_energy``: a
dissipative law, or walls that lose energy or do work, whose contacts add their
``WallContact.energy_change``).

* The replica's kinetic energy E travels in ``EngineState.kinetic_energy``
  (set by the driver from the velocities, in float64, at the start of every
  chunk) and changes at each collision by the law's ``energy_change``; the
  chunk tallies ``energy_time`` = int E dt (E is constant between collisions,
  so this is exact) and ``energy_lost``.  psi over a chunk is then
  energy_time / (N T) (:class:`jaxdem.results.RunData`), measured, not assumed.
  Rough disks carry their rotational part E_rot (``EngineState.rotational_energy``,
  the law's ``rotational_change``) the same way (``rotational_time``): psi is
  then the translational (E - E_rot)/N and psi_rot = <I omega^2> = 2 E_rot/N.
* Inelastic collapse (McNamara & Young): with e < 1 a few disks can collide
  ever faster, an infinite number of times in a finite time.  A replica whose
  last COLLAPSE_RUN collisions each followed the previous one within
  COLLAPSE_FRACTION x L / sqrt(E/N) (a box crossing at the current speed) is
  flagged INELASTIC_COLLAPSE instead of spinning until its event budget.  In
  a healthy gas consecutive collisions of a replica are ~1e-4 box crossings
  apart at N = 64; zero-time chains (Newton's cradle) are a handful long.
* Under shear (``sheared``) the peculiar kinetic energy also changes along
  every flight and at every collision by the shear work, which this observer
  does not follow: E stays the chunk's start value (the driver measures it
  each chunk), used only for the collapse time scale, and ``energy_time`` is
  NaN (psi comes from the stress observer's exact kinetic integral, which the
  results take instead).  ``energy_lost`` and the rotational part are exact.
* Under gravity (``falling``, a channel) E changes along every flight too:
  with the loop's velocities v0 at the clock reset, E(t) = E0 - g P t +
  g^2 M t^2 / 2 (P = sum m v0_y, M = sum m; pairs conserve P, a wall
  contact's impulse dp_y changes it and E0 by its dE + g t dp_y), integrated
  in closed form; at a clock reset E0 and P move on to the new v0.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..stats import mean_sem
from ..status import Status, merge_status
from .base import Observer

__all__ = ["DissipationObserver", "COLLAPSE_RUN", "COLLAPSE_FRACTION"]

#: Consecutive near-simultaneous collisions that mean inelastic collapse.
COLLAPSE_RUN = 1000
#: "Near-simultaneous": within this fraction of a box crossing time.
COLLAPSE_FRACTION = 1e-10


@dataclasses.dataclass(frozen=True)
class DissipationObserver(Observer):
    rotates: bool = False
    sheared: bool = False
    falling: bool = False
    name: str = "dissipation"
    int_fields: tuple = ("rapid",)

    float_fields: tuple = ("energy_lost", "since_collision")

    # The energies and their time integrals ride in the carry, not in the loop's
    # accumulators, so that a clock reset can integrate up to it: in a sampled chunk
    # the clock jumps from the last event to the sample time, a stretch no event
    # sees (it was missed once: psi 20 % low in a dissipative diffusion scene).
    def init(self, ctx, state):
        dtype = ctx.dtype
        zero = jnp.zeros(ctx.batch_shape, dtype)
        carry = {"energy": state.kinetic_energy.astype(dtype), "energy_time": zero,
                 "last": zero}
        if self.falling:
            # sum m v_y and sum m of the disks: E(t) = E - g P t + g^2 M t^2 / 2
            mass = 1.0 if state.inv_mass is None else 1.0 / state.inv_mass
            vy = state.velocity[..., 1]
            carry["momentum_y"] = jnp.sum(mass * vy, axis=-1).astype(dtype)
            carry["mass"] = jnp.sum(mass * jnp.ones_like(vy), axis=-1).astype(dtype)
        if self.rotates:
            carry.update(rotational=state.rotational_energy.astype(dtype), rotational_time=zero)
        return carry

    @staticmethod
    def _integrate(carry, dt, t=None, g=None):
        """int E dt over the dt before ``t`` (since the clock reset; only under gravity,
        where E is a quadratic in t, ``g`` its acceleration)."""
        if g is None:
            out = dict(carry, energy_time=carry["energy_time"] + carry["energy"] * dt)
        else:
            t0 = t - dt
            integral = (carry["energy"] * dt - g * carry["momentum_y"] * (t * t - t0 * t0) / 2.0
                        + g * g * carry["mass"] * (t * t * t - t0 * t0 * t0) / 6.0)
            out = dict(carry, energy_time=carry["energy_time"] + integral)
        if "rotational" in carry:
            out["rotational_time"] = carry["rotational_time"] + carry["rotational"] * dt
        return out

    def on_rebase(self, ctx, carry, shift):
        if self.falling:
            g, c = ctx.geometry.walls[3], shift.clock
            carry = self._integrate(carry, c - carry["last"], c, g)
            # the clock reset: v0 -> v0 - g c
            carry = dict(carry, energy=carry["energy"] - g * carry["momentum_y"] * c
                         + 0.5 * g * g * carry["mass"] * c * c,
                         momentum_y=carry["momentum_y"] - g * carry["mass"] * c)
            return dict(carry, last=jnp.zeros_like(carry["last"]))
        return dict(self._integrate(carry, shift.clock - carry["last"]),
                    last=jnp.zeros_like(carry["last"]))

    def on_event(self, ctx, ev, acc, carry):
        dt = jnp.where(ev.active, ev.clock - carry["last"], 0.0)
        g = ctx.geometry.walls[3] if self.falling else None
        carry = dict(self._integrate(carry, dt, carry["last"] + dt, g),
                     last=jnp.where(ev.active, ev.clock, carry["last"]))
        energy = carry["energy"]
        change = 0.0
        if ev.record.energy_change is not None:
            change = jnp.where(ev.valid, ev.record.energy_change, 0.0).astype(energy.dtype)
        acc["energy_lost"] = acc["energy_lost"] + change
        if ev.wall is not None:      # a wall contact's loss (or a moving wall's work)
            change = change + jnp.where(ev.wall.hit, ev.wall.energy_change, 0.0)
            if self.falling:
                # E is kept in the reset's velocities v0 = v + g t: a wall impulse dp_y
                # at t changes it by dE + g t dp_y (pairs conserve momentum)
                dpy = jnp.where(ev.wall.hit, ev.wall.dpy, 0.0).astype(energy.dtype)
                change = change + g * ev.clock * dpy
                carry["momentum_y"] = carry["momentum_y"] + dpy
        if not self.sheared:
            carry["energy"] = energy + change
        if self.rotates:
            carry["rotational"] = carry["rotational"] + jnp.where(
                ev.valid, ev.record.rotational_change, 0.0).astype(energy.dtype)
            if ev.wall is not None:
                carry["rotational"] = carry["rotational"] + jnp.where(
                    ev.wall.hit, ev.wall.rotational_change, 0.0)
        since = acc["since_collision"] + dt
        floor = jnp.finfo(energy.dtype).tiny
        crossing = ctx.geometry.box_length / jnp.sqrt(jnp.maximum(energy, floor) / ctx.n_disks)
        rapid = jnp.where(ev.valid, jnp.where(since < COLLAPSE_FRACTION * crossing,
                                              acc["rapid"] + 1, 0), acc["rapid"])
        acc["rapid"] = rapid
        acc["since_collision"] = jnp.where(ev.valid, 0.0, since)
        acc["status"] = merge_status(acc["status"], rapid > COLLAPSE_RUN,
                                     Status.INELASTIC_COLLAPSE)
        return acc, carry

    def finish(self, ctx, carry, acc, F):
        state = {"kinetic_energy": carry["energy"].astype(jnp.float64)}
        energy_time = carry["energy_time"]
        if self.sheared:
            energy_time = jnp.full_like(energy_time, jnp.nan)
        tally = {"energy_time": energy_time, "energy_lost": acc["energy_lost"]}
        if self.rotates:
            state["rotational_energy"] = carry["rotational"].astype(jnp.float64)
            tally["rotational_time"] = carry["rotational_time"]
        return state, tally

    def measure(self, run, per_replica, per_chunk, curves):
        if not self.rotates:
            return
        rotational = np.stack([np.asarray(t.rotational_time, np.float64) for t in run.tallies])
        elapsed = run.series["elapsed"]
        n = run.scene.n_disks
        with np.errstate(invalid="ignore", divide="ignore"):
            # psi_rot = <I omega^2> = 2 E_rot / N, time averaged like psi
            per_chunk["rotational_temperature"] = 2.0 * rotational / (n * elapsed)
            per_replica["rotational_temperature"] = 2.0 * rotational.sum(axis=0) / (
                n * elapsed.sum(axis=0))
            per_replica["rotational_ratio"] = per_replica["rotational_temperature"] / run.psi

    def summary(self, result):
        if not self.rotates:
            return {}
        healthy = result.healthy
        return {name: mean_sem(result.per_replica[name], healthy)
                for name in ("rotational_temperature", "rotational_ratio")}
