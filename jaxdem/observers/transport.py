"""Transport: shear viscosity and thermal conductivity of the gas at rest, by the
Einstein-Helfand relations (equilibrium; ``Scene.transport``).

For hard disks the fluxes are impulsive, and their time integrals -- the
Helfand moments -- are exact in event-driven form (no sampling of forces):

    G_xy(t)  = int_0^t sum_i m v_ix v_iy dt' + sum_collisions r_x dp_y,
    G_n(t)   = int_0^t sum_i m (v_ix^2 - v_iy^2)/2 dt' + sum_coll (r_x dp_x - r_y dp_y)/2,
    G_q,a(t) = int_0^t sum_i e_i v_ia dt' + sum_collisions r_a de,

r = x_p - x_k the contact vector (minimum image), dp and de the momentum and
kinetic energy disk p receives, e_i = m |v_i|^2 / 2.  (The convective term
<e> sum_i v_i of the heat flux vanishes: the total momentum of equal disks is
zero.)  G_xy and G_n are the two independent traceless shear components (the
second is G_xy in axes turned by 45 degrees), so each gives eta.  Then

    eta    = lim 1/(2 A k_B T) d<(G(t0 + t) - G(t0))^2>/dt,
    lambda = lim 1/(2 A k_B T^2) d<(G_q,a(t0 + t) - G_q,a(t0))^2>/dt,

with k_B T = m psi N/(N - 1) (N disks at zero total momentum: 2N - 2 degrees of
freedom share the kinetic energy N m psi; m = k_B = 1), the slope fitted over the
diffusion fit window (after the first collision times, where the flux
correlation decays).  The Enskog values are taken at the same T.
In 2D both coefficients grow with ln N (long-time tails): report N.

* Device: ``EngineState.transport`` (the moments since the measurement began,
  in float64, a ring of origins as the diffusion correlator keeps, the sample
  interval) and ``ChunkTally.transport`` (sums of squared increments per lag
  and component, and pairs).  Within a chunk the fluxes are carried per
  replica and integrated at every event and every clock reset (the last
  stretch to each sample time included).
* Host: ``eta`` (mean of the two shear components) and ``lambda`` (mean of x
  and y) per replica, in m sqrt(psi)/d and k_B sqrt(psi)/d; the summary key
  ``transport`` with ``viscosity``, ``thermal_conductivity`` and ``theory``
  (Enskog, :func:`jaxdem.theory.enskog_viscosity`,
  :func:`jaxdem.theory.enskog_conductivity`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import theory
from ..layout import from_loop, to_loop
from ..stats import mean_sem
from .base import Observer

__all__ = ["TransportState", "TransportTally", "Transport", "initial_state", "reset",
           "COMPONENTS"]

#: The Helfand moments, in order: two shear components, the heat moment along x, y.
COMPONENTS = ("xy", "n", "qx", "qy")


class TransportState(NamedTuple):
    moment: jax.Array          # (4,) float64 Helfand moments since the measurement began
    origin_moment: jax.Array   # (O, 4) float64 the moments at the stored origins
    origin_sample: jax.Array   # (O,) int32 sample index of each origin, -1 = empty
    sample: jax.Array          # () int32 samples taken since the measurement started
    interval: jax.Array        # () sample interval in the replica's time unit


class TransportTally(NamedTuple):
    squares: jax.Array         # (G, 4) sums of squared increments per lag
    pairs: jax.Array           # (G,) int32 (origin, sample) pairs per lag


def initial_state(lags, origins, interval, dtype) -> TransportState:
    return TransportState(moment=jnp.zeros(4, jnp.float64),
                          origin_moment=jnp.zeros((origins, 4), jnp.float64),
                          origin_sample=jnp.full((origins,), -1, jnp.int32),
                          sample=jnp.zeros((), jnp.int32), interval=jnp.asarray(interval, dtype))


def reset(state: TransportState) -> TransportState:
    """Start of the measurement: moments from zero, no origins."""
    return state._replace(moment=jnp.zeros_like(state.moment),
                          origin_sample=jnp.full_like(state.origin_sample, -1),
                          sample=jnp.zeros_like(state.sample))


def _fluxes(vx, vy, axis):
    """(4, ...) the kinetic fluxes: m v_x v_y, m (v_x^2 - v_y^2)/2, e v_x, e v_y (m = 1)."""
    e = 0.5 * (vx * vx + vy * vy)
    return jnp.stack([jnp.sum(vx * vy, axis=axis), 0.5 * jnp.sum(vx * vx - vy * vy, axis=axis),
                      jnp.sum(e * vx, axis=axis), jnp.sum(e * vy, axis=axis)])


@dataclasses.dataclass(frozen=True)
class Transport(Observer):
    lags: int = 2
    name: str = "transport"

    def init(self, ctx, state):
        nb = ctx.layout.batch_dims
        t = state.transport
        wide = jnp.float64
        vx = to_loop(state.velocity[..., 0], nb).astype(wide)
        vy = to_loop(state.velocity[..., 1], nb).astype(wide)
        return {"flux": _fluxes(vx, vy, 0), "moment": to_loop(t.moment, nb),
                "origin_moment": to_loop(t.origin_moment, nb, (1, 0)),       # (4, O, *B)
                "origin_sample": to_loop(t.origin_sample, nb), "sample": t.sample,
                "interval": t.interval,
                "last": jnp.zeros(ctx.batch_shape, ctx.dtype),
                "squares": jnp.zeros((4, self.lags) + ctx.batch_shape, wide),
                "pairs": jnp.zeros((1, self.lags) + ctx.batch_shape, jnp.int32)}

    def on_event(self, ctx, ev, acc, carry):
        wide = jnp.float64
        dt = jnp.where(ev.active, ev.clock - carry["last"], 0.0).astype(wide)
        moment = carry["moment"] + carry["flux"] * dt[None]
        old = _fluxes(ev.old.vx.astype(wide), ev.old.vy.astype(wide), 0)
        new = _fluxes(ev.new.vx.astype(wide), ev.new.vy.astype(wide), 0)
        vx0, vy0 = ev.old.vx[1].astype(wide), ev.old.vy[1].astype(wide)
        vx1, vy1 = ev.new.vx[1].astype(wide), ev.new.vy[1].astype(wide)
        rx, ry = ev.rx.astype(wide), ev.ry.astype(wide)
        dpx, dpy = vx1 - vx0, vy1 - vy0
        de = 0.5 * (vx1 * vx1 + vy1 * vy1 - vx0 * vx0 - vy0 * vy0)
        collisional = jnp.stack([rx * dpy, 0.5 * (rx * dpx - ry * dpy), rx * de, ry * de])
        valid = ev.valid[None]
        return acc, dict(carry, moment=moment + jnp.where(valid, collisional, 0.0),
                         flux=carry["flux"] + jnp.where(valid, new - old, 0.0),
                         last=jnp.where(ev.active, ev.clock, carry["last"]))

    def on_rebase(self, ctx, carry, shift):
        dt = (shift.clock - carry["last"]).astype(jnp.float64)
        return dict(carry, moment=carry["moment"] + carry["flux"] * dt[None],
                    last=jnp.zeros_like(carry["last"]))

    def at_sample(self, ctx, carry, F, ok):
        lay = ctx.layout
        origins = carry["origin_sample"].shape[0]
        sample = carry["sample"]
        lag = sample - carry["origin_sample"]                    # (O, *B)
        use = (carry["origin_sample"] >= 0) & (lag < self.lags) & ok[None]
        lag = jnp.where(use, lag, self.lags)                      # out of range: dropped
        increment = carry["moment"][:, None] - carry["origin_moment"]     # (4, O, *B)
        squares = lay.scatter_add(carry["squares"], lag, increment * increment)
        pairs = lay.scatter_add(carry["pairs"], lag, jnp.ones((1,) + lag.shape, jnp.int32))
        # a new origin every ceil(G / O) samples, in a ring of O
        spacing = -(-self.lags // origins)
        slot = (sample // spacing) % origins
        write = ((sample % spacing) == 0) & ok
        here = (jnp.arange(origins)[(slice(None),) + (None,) * lay.batch_dims] == slot) & write
        origin_moment = jnp.where(here[None], carry["moment"][:, None], carry["origin_moment"])
        origin_sample = jnp.where(here, sample, carry["origin_sample"])
        return dict(carry, squares=squares, pairs=pairs, origin_moment=origin_moment,
                    origin_sample=origin_sample, sample=sample + ok.astype(jnp.int32))

    def finish(self, ctx, carry, acc, F):
        nb = ctx.layout.batch_dims
        state = TransportState(
            moment=from_loop(carry["moment"], nb),
            origin_moment=from_loop(carry["origin_moment"], nb, (1, 0)),
            origin_sample=from_loop(carry["origin_sample"], nb), sample=carry["sample"],
            interval=carry["interval"])
        tally = TransportTally(squares=from_loop(carry["squares"], nb, (1, 0)),
                               pairs=from_loop(carry["pairs"][0], nb))
        return {"transport": state}, {"transport": tally}

    def measure(self, run, per_replica, per_chunk, curves):
        scene = run.scene
        squares = sum(np.asarray(t.transport.squares, np.float64) for t in run.tallies)
        pairs = sum(np.asarray(t.transport.pairs, np.float64) for t in run.tallies)
        interval = np.asarray(run.final_state.transport.interval, np.float64)
        area = scene.box_length ** 2
        window = scene.fit_window_time
        replicas = squares.shape[0]
        eta, lam = np.empty(replicas), np.empty(replicas)
        curve = np.empty_like(squares)
        # the temperature of N disks at zero total momentum: 2N - 2 degrees of freedom
        # share the kinetic energy N m psi, so k_B T = m psi N/(N - 1)
        finite = scene.n_disks / (scene.n_disks - 1.0)
        for r in range(replicas):
            sqrt_psi = math.sqrt(run.psi[r])
            kt = run.psi[r] * finite
            with np.errstate(invalid="ignore", divide="ignore"):
                mean_sq = squares[r] / pairs[r][:, None]
            lag_time = np.arange(self.lags) * interval[r]
            lo, hi = window[0] / sqrt_psi, window[1] / sqrt_psi
            use = (lag_time >= lo) & (lag_time <= hi) & (pairs[r] > 0)
            slopes = [np.polyfit(lag_time[use], mean_sq[use, c], 1)[0]
                      if use.sum() >= 2 else np.nan for c in range(4)]
            # in the replica's own units, then to m sqrt(psi)/d and k_B sqrt(psi)/d
            eta[r] = 0.5 * (slopes[0] + slopes[1]) / (2.0 * area * kt) / sqrt_psi
            lam[r] = 0.5 * (slopes[2] + slopes[3]) / (2.0 * area * kt**2) / sqrt_psi
            # <dG^2>/(A k_B T) (and /(A k_B T^2)) against lag time in d/sqrt(psi): slope 2 eta
            curve[r] = mean_sq / (area * np.array([kt, kt, kt**2, kt**2]))
        per_replica.update(viscosity_gk=eta, thermal_conductivity_gk=lam)
        curves.update(transport_lag_time=np.arange(self.lags) * scene.sample_time,
                      transport_helfand=curve)

    def summary(self, result):
        scene, healthy = result.scene, result.healthy
        nu = scene.solid_fraction
        # Enskog at the system's k_B T = m psi N/(N - 1), in sqrt(psi) units
        psi_t = scene.n_disks / (scene.n_disks - 1.0)
        return {"transport": {
            "viscosity": mean_sem(result.per_replica["viscosity_gk"], healthy),
            "thermal_conductivity": mean_sem(result.per_replica["thermal_conductivity_gk"],
                                             healthy),
            "theory": {"viscosity": float(theory.enskog_viscosity(nu, psi_t)),
                       "thermal_conductivity": float(theory.enskog_conductivity(nu, psi_t)),
                       "viscosity_dilute": float(theory.enskog_viscosity(nu, psi_t, dilute=True)),
                       "thermal_conductivity_dilute": float(
                           theory.enskog_conductivity(nu, psi_t, dilute=True)),
                       "temperature": "k_B T = m psi N/(N - 1) (zero total momentum)"},
            "n": scene.n_disks,
            "method": "Einstein-Helfand (impulsive moments), slope over fit_window",
            "fit_window": list(scene.fit_window_time),
            "units": "viscosity m sqrt(psi)/d, thermal conductivity k_B sqrt(psi)/d"}}
