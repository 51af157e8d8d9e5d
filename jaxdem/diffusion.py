"""Self-diffusion: on-the-fly MSD and VACF on a fixed lag grid (Hunt 1997, eq. 21).

Contract
--------
* Sampling happens at fixed intervals of simulated time (the engine advances
  every replica to each sample time exactly), every ``stride`` samples a new
  time origin is stored in a ring buffer of ``origins`` slots, and each sample
  adds, for every live origin at lag ``l = sample - origin`` (l < ``lags``),
  sum_disks dx dx, dy dy, dx dy (unwrapped displacements, across periodic
  boundaries) and sum_disks vx vx0, vy vy0 to per-lag accumulators.  Memory
  is fixed by ``lags`` and ``origins`` -- it never grows with run length.
* The accumulators are part of the chunk tally; the host sums chunks and
  :func:`analyse` turns the sums into MSD and VACF curves and diffusion
  coefficients.  All host-side analysis is NumPy, float64.

Estimators (units d psi^(1/2) once divided by psi^(1/2) in simulation units)
* Particle tracking (eq. 21): D_ij = <dx_i dx_j>/(2t) at long times; the slope
  of a least-squares line through the MSD over a fit window that skips the
  ballistic start, not forced through the origin (as Hunt does, Fig. 3).
* Green-Kubo: D = int_0^t_max C(t) dt, C the VACF per component, trapezoid
  rule on the lag grid; the two components are averaged.

Finite box and the 2D tail: in 2D the VACF decays as 1/t at long times
(Alder & Wainwright), so D grows like ln t in an infinite system; in a
periodic box of side L the tail is cut off once sound has crossed the box
(t ~ L / c_sound, a few collision times for Hunt's cells), so both
estimators converge to a box-dependent D, larger than Enskog's eq. 17.
The MSD slope over [t_fit_min, t_max] and the VACF integral to t_max measure
the same quantity if t_max is past the cut-off; they are reported side by side.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .layout import SINGLE, from_loop, to_loop

__all__ = ["DiffusionState", "DiffusionTally", "initial_state", "reset", "empty_tally",
           "correlate", "record_sample", "to_loop_layout", "from_loop_layout", "analyse",
           "fit_line"]


class DiffusionState(NamedTuple):
    image: jax.Array            # (N, 2) int32 periodic images crossed (unwrapped = pos + L image)
    # Origins are stored component-major, (O, 2, N): the correlator's sums run
    # over disks, the minor axis, so they vectorize (the (O, N, 2) layout was 3x
    # slower per sample under vmap; see record_sample).
    origin_position: jax.Array  # (O, 2, N) unwrapped positions at the stored origins
    origin_velocity: jax.Array  # (O, 2, N)
    origin_sample: jax.Array    # (O,) int32 sample index of each origin, -1 = empty
    sample: jax.Array           # () int32 samples taken since the measurement started
    interval: jax.Array         # () sample interval in the simulation's time unit
    # sheared scenes only (jaxdem.observers.diffusion): per disk the x displacement the
    # sliding images added at crossings (sum of sy delta), and int (y_u - L/2) dt at
    # the last clock reset, whose gamma multiple is the streaming part of x_u
    offset_shift: jax.Array | None = None   # (N,)
    y_integral: jax.Array | None = None     # (N,)


class DiffusionTally(NamedTuple):
    msd: jax.Array    # (G, 3) sums of dx dx, dy dy, dx dy over (origin, disk) pairs
    vacf: jax.Array   # (G, 2) sums of vx vx0, vy vy0
    pairs: jax.Array  # (G,) int32 (origin, sample) pairs per lag (x N disks)


def initial_state(n_disks, lags, origins, interval, dtype, sheared=False):
    extra = {}
    if sheared:
        # float64 whatever the scene's dtype: both grow like L t (the non-affine
        # displacement they give is small only as their difference)
        extra = dict(offset_shift=jnp.zeros((n_disks,), jnp.float64),
                     y_integral=jnp.zeros((n_disks,), jnp.float64))
    return DiffusionState(**extra,
        image=jnp.zeros((n_disks, 2), jnp.int32),
        origin_position=jnp.zeros((origins, 2, n_disks), dtype),
        origin_velocity=jnp.zeros((origins, 2, n_disks), dtype),
        origin_sample=jnp.full((origins,), -1, jnp.int32),
        sample=jnp.zeros((), jnp.int32),
        interval=jnp.asarray(interval, dtype),
    )


def reset(state: DiffusionState) -> DiffusionState:
    """Forget all origins (start of the measurement: no pair spans the warm-up)."""
    return state._replace(origin_sample=jnp.full_like(state.origin_sample, -1),
                          sample=jnp.zeros_like(state.sample))


def empty_tally(lags, dtype):
    return DiffusionTally(msd=jnp.zeros((lags, 3), dtype), vacf=jnp.zeros((lags, 2), dtype),
                          pairs=jnp.zeros((lags,), jnp.int32))


def correlate(layout, state: DiffusionState, tally: DiffusionTally, unwrapped, velocity, ok):
    """Take one sample: maybe store it as an origin, then correlate with every live origin.

    Written once for both layouts (:mod:`jaxdem.layout`; batch axes B last):
    ``state.origin_position`` / ``origin_velocity`` (O, 2, N, *B),
    ``origin_sample`` (O, *B), ``sample`` (*B); ``tally.msd`` (3, G, *B),
    ``vacf`` (2, G, *B), ``pairs`` (1, G, *B); ``unwrapped`` and ``velocity``
    (2, N, *B); ``ok`` (*B) which replicas take the sample (the others keep
    state and tally unchanged).  The sums over disks run along the disk axis,
    with replicas as the vector lanes in the batched layout.

    Cost per sample: O x N for the sums, which read the whole origin buffer: for
    an ensemble that buffer, not the dynamics, sets the price of a diffusion
    scene (``scripts/bench_scenes.py``), so only the new origin's slot is
    written (selecting over the whole buffer every sample tripled its memory
    traffic), in the component-major (O, 2, N) layout (the (O, N, 2) layout was
    3x slower per sample).
    """
    lags = tally.pairs.shape[1]
    origins = state.origin_position.shape[0]
    stride = -(-lags // origins)  # ceil: an origin lives `lags` samples before its slot is reused
    s = state.sample
    slot = (s // stride) % origins
    new_origin = ((s % stride) == 0) & ok
    write = jnp.where(new_origin, slot, origins)              # out of range: no write
    origin_position = layout.write_slot(state.origin_position, write, unwrapped)
    origin_velocity = layout.write_slot(state.origin_velocity, write, velocity)
    slots = jnp.arange(origins).reshape((origins,) + (1,) * s.ndim)
    origin_sample = jnp.where((slots == slot[None]) & new_origin[None], s[None],
                              state.origin_sample)            # (O, *B)

    lag = s[None] - origin_sample
    live = (origin_sample >= 0) & (lag < lags) & ok[None]
    d = unwrapped[None] - origin_position                     # (O, 2, N, *B)
    msd = jnp.stack([jnp.sum(d[:, 0] ** 2, 1), jnp.sum(d[:, 1] ** 2, 1),
                     jnp.sum(d[:, 0] * d[:, 1], 1)])          # (3, O, *B)
    vv = jnp.sum(velocity[None] * origin_velocity, axis=2)    # (O, 2, *B)
    index = jnp.where(live, lag, 0)
    weight = live.astype(msd.dtype)[None]
    tally = DiffusionTally(
        msd=layout.scatter_add(tally.msd, index, msd * weight),
        vacf=layout.scatter_add(tally.vacf, index, jnp.moveaxis(vv, 1, 0) * weight),
        pairs=layout.scatter_add(tally.pairs, index, live.astype(jnp.int32)[None]),
    )
    state = state._replace(origin_position=origin_position, origin_velocity=origin_velocity,
                           origin_sample=origin_sample, sample=s + ok.astype(s.dtype))
    return state, tally


#: Axis permutations (over the non-batch axes) from the public layout to the loop
#: layout (:func:`jaxdem.layout.to_loop`); ``pairs`` also gains a leading size-1 axis.
_LOOP_AXES = {"image": (1, 0), "origin_position": None, "origin_velocity": None,
              "origin_sample": None, "sample": None, "interval": None,
              "offset_shift": None, "y_integral": None,
              "msd": (1, 0), "vacf": (1, 0), "pairs": None}


def to_loop_layout(state: DiffusionState, tally: DiffusionTally, batch_dims: int):
    """Public pytrees (leading batch axes, ``image`` (N, 2), ``msd`` (G, 3)) ->
    the layout of :func:`correlate` (batch axes last, component-major)."""
    move = lambda name, x: None if x is None else to_loop(x, batch_dims, _LOOP_AXES[name])
    state = DiffusionState(**{f: move(f, getattr(state, f)) for f in DiffusionState._fields})
    tally = DiffusionTally(msd=move("msd", tally.msd), vacf=move("vacf", tally.vacf),
                           pairs=move("pairs", tally.pairs)[None])
    return state, tally


def from_loop_layout(state: DiffusionState, tally: DiffusionTally, batch_dims: int):
    """Inverse of :func:`to_loop_layout`."""
    move = lambda name, x: None if x is None else from_loop(x, batch_dims, _LOOP_AXES[name])
    state = DiffusionState(**{f: move(f, getattr(state, f)) for f in DiffusionState._fields})
    tally = DiffusionTally(msd=move("msd", tally.msd), vacf=move("vacf", tally.vacf),
                           pairs=move("pairs", tally.pairs[0]))
    return state, tally


def record_sample(state: DiffusionState, tally: DiffusionTally, unwrapped, velocity):
    """:func:`correlate` for one replica in the public layout: ``unwrapped`` and
    ``velocity`` (N, 2), ``state`` and ``tally`` as :func:`initial_state` and
    :func:`empty_tally` build them."""
    state, tally = to_loop_layout(state, tally, 0)
    state, tally = correlate(SINGLE, state, tally, jnp.asarray(unwrapped).T,
                             jnp.asarray(velocity).T, jnp.asarray(True))
    return from_loop_layout(state, tally, 0)


def fit_line(t, y, weights=None):
    """Least-squares line y = a + b t (not forced through the origin); returns (a, b)."""
    t = np.asarray(t, np.float64)
    y = np.asarray(y, np.float64)
    w = np.ones_like(t) if weights is None else np.asarray(weights, np.float64)
    design = np.stack([np.ones_like(t), t], axis=-1) * np.sqrt(w)[:, None]
    coef, *_ = np.linalg.lstsq(design, y * np.sqrt(w), rcond=None)
    return float(coef[0]), float(coef[1])


def analyse(msd_sum, vacf_sum, pairs, n_disks, interval, fit_window):
    """Curves and coefficients of ONE replica, in simulation units.

    ``msd_sum`` (G, 3), ``vacf_sum`` (G, 2), ``pairs`` (G,) summed over the run;
    ``interval`` the sample interval; ``fit_window`` (t_min, t_max) for the MSD
    line.  Returns dict with ``lag_time`` (G,), ``msd`` (G, 3), ``vacf`` (G, 2)
    and ``D_xx``, ``D_yy``, ``D_xy`` (MSD slopes / 2) and ``D_green_kubo``.
    """
    pairs = np.asarray(pairs, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        msd = np.asarray(msd_sum, np.float64) / (pairs[:, None] * n_disks)
        vacf = np.asarray(vacf_sum, np.float64) / (pairs[:, None] * n_disks)
    lag_time = np.arange(pairs.size) * float(interval)
    sel = (lag_time >= fit_window[0]) & (lag_time <= fit_window[1]) & (pairs > 0)
    out = {"lag_time": lag_time, "msd": msd, "vacf": vacf}
    for c, name in enumerate(("D_xx", "D_yy", "D_xy")):
        out[name] = fit_line(lag_time[sel], msd[sel, c])[1] / 2.0 if sel.sum() >= 2 else np.nan
    ok = pairs > 0
    out["D_green_kubo"] = float(np.mean(np.trapezoid(vacf[ok], lag_time[ok], axis=0)))
    return out
