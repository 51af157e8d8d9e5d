"""Thermal channels: exact flight update over the whole sigma range, slice crossings,
the periodic temperature boundary, estimator agreement and the BiFo >> 1 limit."""

import math
from decimal import Decimal, getcontext

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import theory
from jaxdem import initial_ensemble, simulate
from jaxdem.thermal import flux_integral, relax, slice_crossing_sum

getcontext().prec = 90

T_COLLISION = float(theory.collision_interval(0.3))
SIGMAS = [0.0] + [T_COLLISION * 10.0**p for p in range(-12, 13)] + [math.inf]


def _exact_phi(phi0, tau, uy, sigma, gamma):
    """phi(tau) from sigma dtheta/dt = y/L - theta in 90-digit decimal arithmetic."""
    phi0, tau, uy, gamma = map(Decimal, (phi0, tau, uy, gamma))
    if sigma == 0:
        return Decimal(0) if tau > 0 else phi0
    if math.isinf(sigma):
        return phi0 - uy * gamma * tau
    s = Decimal(sigma)
    e = (-tau / s).exp()
    return phi0 * e - uy * gamma * s * (1 - e)


def _exact_flux(phi0, tau, uy, sigma, gamma):
    phi0, tau, uy, gamma = map(Decimal, (phi0, tau, uy, gamma))
    if sigma == 0:
        return Decimal(0)
    if math.isinf(sigma):
        return uy * (phi0 * tau - uy * gamma * tau * tau / 2)
    s = Decimal(sigma)
    e = (-tau / s).exp()
    return uy * (phi0 * s * (1 - e) - uy * gamma * s * (tau - s * (1 - e)))


def _rate(sigma):
    return jnp.array([1.0 / sigma if sigma > 0 else jnp.inf])


@pytest.mark.parametrize("uy", [-1.3, 1e-9, 0.0, 2.0])
@pytest.mark.parametrize("tau", [0.0, 1e-7, 0.42, 37.0])
def test_flight_update_matches_high_precision_over_whole_sigma_range(uy, tau):
    phi0, gamma = 0.31, 1.0 / 9.7
    for sigma in SIGMAS:
        got = relax(jnp.array([[phi0]]), jnp.array([tau]), jnp.array([uy]), _rate(sigma), gamma)
        got_flux = flux_integral(jnp.array([[phi0]]), jnp.array([tau]), jnp.array([uy]),
                                 _rate(sigma), gamma)
        assert np.all(np.isfinite(np.asarray(got))) and np.all(np.isfinite(np.asarray(got_flux)))
        want = float(_exact_phi(phi0, tau, uy, sigma, gamma))
        want_flux = float(_exact_flux(phi0, tau, uy, sigma, gamma))
        assert float(got[0, 0]) == pytest.approx(want, rel=1e-14, abs=1e-300), sigma
        assert float(got_flux[0, 0]) == pytest.approx(want_flux, rel=1e-13, abs=1e-300), sigma


def _brute_force_crossings(phi0, tau, uy, y_end, sigma, gamma, spacing):
    """Enumerate every crossing of the lines (j + 1/2) spacing one by one (decimal)."""
    y_start = y_end - uy * tau
    lo, hi = sorted((y_start, y_end))
    j_lo = math.floor(lo / spacing - 0.5) - 1
    j_hi = math.ceil(hi / spacing - 0.5) + 1
    total = Decimal(0)
    for j in range(j_lo, j_hi + 1):
        line = (j + 0.5) * spacing
        inside = (y_start < line <= y_end) if uy > 0 else (y_end <= line < y_start)
        if uy != 0 and inside:
            t = abs(line - y_start) / abs(uy)
            total += (1 if uy > 0 else -1) * _exact_phi(phi0, t, uy, sigma, gamma)
    return float(total)


@pytest.mark.parametrize("uy,tau,y_end", [
    (0.9, 3.0, 5.1),     # a few slices
    (-0.7, 40.0, 2.2),   # many slices and several laps through the periodic boundary
    (2.5, 0.01, 4.0),    # no crossing
    (-1e-6, 1e4, 3.3),   # creeping: one crossing after a long time
    (1.2, 400.0, 7.0),   # ~ 50 laps
])
def test_slice_sum_matches_enumerated_crossings(uy, tau, y_end):
    L, K = 9.7, 4
    gamma, spacing, phi0 = 1.0 / L, L / K, -0.2
    for sigma in SIGMAS:
        got = float(slice_crossing_sum(jnp.array([[phi0]]), jnp.array([tau]), jnp.array([uy]),
                                       jnp.array([y_end]), _rate(sigma), gamma, spacing)[0, 0])
        want = _brute_force_crossings(phi0, tau, uy, y_end, sigma, gamma, spacing)
        assert math.isfinite(got)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-14 * max(1.0, abs(uy) * tau)), sigma


def test_periodic_temperature_boundary_against_direct_integration():
    """A disk flying up through y = L: integrate sigma dtheta/dt = y/L - theta with
    the wrapped y and Hunt's rule theta -> theta - 1 at the top, by RK4; the engine's
    phi + y_wrapped/L must give the same theta."""
    L, sigma, uy, y0, theta0 = 10.0, 1.7, 0.9, 8.0, 0.25
    tau = 6.0  # crosses y = L at t = 2.22
    steps = 60_000
    h = tau / steps
    y, theta = y0, theta0
    for _ in range(steps):
        f = lambda yy, th: (yy / L - th) / sigma
        k1 = f(y, theta)
        k2 = f(y + 0.5 * h * uy, theta + 0.5 * h * k1)
        k3 = f(y + 0.5 * h * uy, theta + 0.5 * h * k2)
        k4 = f(y + h * uy, theta + h * k3)
        theta += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6
        y += h * uy
        if y >= L:  # Hunt's rule at the top: reintroduced at the bottom with theta - 1
            y -= L  # (y/L - theta is unchanged, so the step that crosses needs no split)
            theta -= 1.0
    phi = relax(jnp.array([[theta0 - y0 / L]]), jnp.array([tau]), jnp.array([uy]),
                jnp.array([1.0 / sigma]), 1.0 / L)
    y_wrapped = (y0 + uy * tau) % L
    assert float(phi[0, 0]) + y_wrapped / L == pytest.approx(theta, abs=2e-4)


def test_scene_without_channels_carries_no_thermal_state():
    scene = jd.Scene(16, 0.3)
    state, _ = initial_ensemble(scene, 2)
    assert state.thermal is None
    _, tally = jax.jit(jax.vmap(jd.run_chunk(scene), in_axes=(0, None, None)))(state, 5, 500)
    assert tally.thermal is None
    thermal_scene = jd.Scene(16, 0.3, bifo=(1.0,))
    th_state, _ = initial_ensemble(thermal_scene, 2)
    n_plain = len(jax.tree_util.tree_leaves(state))
    assert len(jax.tree_util.tree_leaves(th_state)) == n_plain + 3   # deviation, age, rate
    # the compiled loop of the plain scene has no exp/expm1 (thermal relaxation) in it
    jaxpr = str(jax.make_jaxpr(jd.run_chunk(scene))(
        jax.tree_util.tree_map(lambda x: x[0], state), 5, 500))
    assert "expm1" not in jaxpr and "exp " not in jaxpr


def test_thermal_channels_do_not_change_the_dynamics():
    plain = simulate(jd.Scene(24, 0.3), replicas=2, collisions_per_particle=40, seed=3)
    hot = simulate(jd.Scene(24, 0.3, bifo=(0.1, 3.0), slices=3), replicas=2,
                   collisions_per_particle=40, equilibrate=0, seed=3)
    # the thermal scene equilibrates THERMAL_WARMUP first, so compare from the same start
    plain2 = simulate(jd.Scene(24, 0.3), replicas=2, collisions_per_particle=40,
                      equilibrate=hot.equilibrate, seed=3)
    np.testing.assert_array_equal(np.asarray(plain2.final_state.position),
                                  np.asarray(hot.final_state.position))
    assert hot.equilibrate >= 20.0 and plain.equilibrate == 0.0


def test_estimators_agree_and_large_bifo_limit():
    """(1) slice and flux estimators agree within their errors; (2) for BiFo >> 1
    the disk follows the fluid with phi = -u_y sigma gamma, so k -> nu sigma psi^(1/2)
    (the BiFo -> inf limit of eq. 15, which needs only <u_y^2> = psi), with an
    O(1/BiFo) correction from the relaxation after each collision; (3) sigma = 0
    gives exactly no flux."""
    nu = 0.3
    scene = jd.Scene(32, nu, bifo=(1.0, 1000.0), sigma=(0.0,), slices=2)
    result = simulate(scene, replicas=16, collisions_per_particle=100, seed=1)
    entries = result.summary()["conductivity"]
    for e in entries[:2]:
        a, b = e["k_flux"], e["k_slices"]
        assert abs(a["mean"] - b["mean"]) < 3 * math.hypot(a["sem"], b["sem"])
        assert b["sem"] >= 0.9 * a["sem"]  # slice average has no more variance than slices
    large = entries[1]
    limit = nu * large["sigma"]  # nu sigma psi^(1/2) / d in units of rho c d psi^(1/2)
    assert large["k_flux"]["mean"] / limit == pytest.approx(1.0, abs=3e-3 + 4 * large["k_flux"]["sem"] / limit)
    assert entries[2]["k_flux"]["mean"] == 0.0 and entries[2]["k_slices"]["mean"] == 0.0


def test_bad_thermal_parameters():
    with pytest.raises(ValueError, match="bifo"):
        jd.Scene(16, 0.3, bifo=(-1.0,))
    with pytest.raises(ValueError, match="sigma"):
        jd.Scene(16, 0.3, sigma=(float("nan"),))
    with pytest.raises(ValueError, match="slices"):
        jd.Scene(16, 0.3, bifo=(1.0,), slices=-2)
    with pytest.raises(ValueError, match="thermal channels"):
        jd.Scene(16, 0.3, slices=4)
