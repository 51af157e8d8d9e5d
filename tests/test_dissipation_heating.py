"""Dissipation heating (Scene.heat_capacity): the kinetic energy inelastic collisions
lose heats the pair's lumped temperatures.  Checked: the energy-heat balance of a
chunk to round-off for every sigma in [0, inf]; Hunt's passive model as c* -> inf;
the conductivity unchanged (the heat is deposited symmetrically in y); the steady
excess of the disks' temperature over the fluid's."""

import math

import jax
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import initial_ensemble


def _scene(**kw):
    start = 1.0 / math.sqrt(float(jd.theory.steady_shear_temperature(0.3, 0.8)))
    return jd.Scene(40, 0.3, shear_rate=start, restitution=0.8, **kw)


def test_kinetic_energy_lost_is_heat_gained_plus_heat_to_the_fluid():
    """Over a chunk: c* psi_0 (sum of the disks' theta gained + the heat passed to the
    fluid) = the kinetic energy lost, to round-off, for sigma = 0 (isothermal disks),
    finite and inf (no exchange).  theta = phi + y_u/L and sum of y_u changes by
    P_y T (the total y momentum, which collisions and crossings keep)."""
    scene = _scene(bifo=(0.5, 0.0, math.inf), heat_capacity=2.0)
    state, _ = initial_ensemble(scene, 3, seed=1)
    after, tally = jax.jit(jax.vmap(jd.run_chunk(scene), in_axes=(0, None, None)))(
        state, 2000, 10**6)
    phi = lambda s: np.asarray(s.thermal.deviation).sum(axis=1)               # (R, C)
    p_y = np.asarray(state.velocity)[:, :, 1].sum(axis=1)
    theta_gained = phi(after) - phi(state) + (p_y * np.asarray(tally.elapsed)
                                              / scene.box_length)[:, None]
    heat_to_fluid = np.asarray(tally.thermal.exchange)
    psi0 = 1.0 / (2.0 * scene.heat_capacity * np.asarray(state.thermal.heating))
    lost = -np.asarray(tally.energy_lost)
    np.testing.assert_allclose(scene.heat_capacity * psi0[:, None]
                               * (theta_gained + heat_to_fluid),
                               np.broadcast_to(lost[:, None], heat_to_fluid.shape), rtol=1e-9)
    # BiFo = 0 (sigma = inf): nothing leaves the disks, to round-off
    assert np.all(np.abs(heat_to_fluid[:, 1]) < 1e-9 * np.abs(heat_to_fluid[:, 0]))


def test_hunts_model_is_the_limit_of_an_infinite_heat_capacity():
    plain = _scene(bifo=(0.5,))
    heated = _scene(bifo=(0.5,), heat_capacity=1e300)
    state, _ = initial_ensemble(plain, 2, seed=3)
    hstate, _ = initial_ensemble(heated, 2, seed=3)
    run = lambda sc, st: jax.jit(jax.vmap(jd.run_chunk(sc), in_axes=(0, None, None)))(
        st, 500, 10**6)
    (_, a), (_, b) = run(plain, state), run(heated, hstate)
    np.testing.assert_allclose(np.asarray(b.thermal.flux), np.asarray(a.thermal.flux),
                               rtol=1e-12)


def test_heating_leaves_the_conductivity_and_sets_the_excess_temperature():
    """Same seed, so the same collisions: the heat deposited at collisions is
    symmetric in y and adds no mean flux (k within 3 sem of the difference); in
    the steady state all the heat reaches the fluid and the disks run hotter than it
    by <phi> = sigma x (heating per disk), both to ~1 % over the run."""
    kw = dict(bifo=(0.5,))
    runs = [jd.simulate(_scene(**kw, **extra), replicas=8, collisions_per_particle=150,
                        equilibrate=40, seed=4, progress=False)
            for extra in ({}, dict(heat_capacity=2.0))]
    diff = runs[1].per_replica["k_flux"][:, 0] - runs[0].per_replica["k_flux"][:, 0]
    assert abs(diff.mean()) < 3 * diff.std(ddof=1) / math.sqrt(diff.size) + 1e-12
    heat = runs[1].summary()["conductivity"][0]["heating"]
    assert heat["to_fluid_fraction"]["mean"] == pytest.approx(1.0, abs=0.02)
    assert heat["excess_temperature"]["mean"] == pytest.approx(
        heat["excess_temperature_balance"]["mean"], rel=0.02)
    assert heat["excess_temperature"]["mean"] > 10 * heat["excess_temperature"]["sem"]
