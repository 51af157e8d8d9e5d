"""Finite Biot numbers (two-node disks, Scene.biot): the modes of the model; Hunt's
lumped disk at Bi = 0 to round-off; at Bi = inf the disk is exactly a lumped surface of
capacity f_s plus an isolated core (an identity between channels of one run); at finite
Bi the measured k against the per-mode flight-time theory."""

import math

import jax
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import initial_ensemble
from jaxdem.thermal import conductivity_ratio_two_node, two_node_modes


def _flux(scene, seed=3):
    state, _ = initial_ensemble(scene, 2, seed=seed)
    _, tally = jax.jit(jax.vmap(jd.run_chunk(scene), in_axes=(0, None, None)))(
        state, 500, 10**6)
    return np.asarray(tally.thermal.flux)


@pytest.mark.parametrize("biot,f", [(1e-14, 0.3), (1e-8, 0.3), (1e-12, 1 - 1e-9), (0.1, 0.3),
                                    (1.0, 0.5), (10.0, 0.02), (1e300, 0.3), (math.inf, 0.3)])
def test_modes_decompose_the_two_node_model(biot, f):
    """sum c_i b_i = 1 (a uniform deviation is all heat); the modes rebuild the model:
    M (1, 1) = sum_i (-r_i) b_i v_i with v_i from b and c; Bi -> 0 puts all weight on
    a mode of rate 1/sigma, to Bi = 1e-14 and f_s = 1 - 1e-9."""
    rates, scale, weight = two_node_modes(biot, f)
    assert float(np.sum(scale * weight)) == pytest.approx(1.0, rel=1e-9)
    assert np.all(rates >= 0) and np.all(np.isfinite(rates))
    if biot < 1e-6:
        assert rates[1] == pytest.approx(1.0, rel=1e-6)
        assert scale[1] * weight[1] == pytest.approx(1.0, rel=1e-6)
    if 0 < biot < math.inf and 1.0 / biot < 1e12:
        k = 1.0 / biot
        m = np.array([[-(1.0 + k) / f, k / f], [k / (1.0 - f), -k / (1.0 - f)]])
        for r in rates:          # -r is an eigenvalue: det(M + r I) = 0, relative to |M|^2
            assert abs(np.linalg.det(m + r * np.eye(2))) < 1e-9 * np.abs(m).max() ** 2


def test_zero_biot_is_hunts_lumped_disk_to_round_off():
    hunt = _flux(jd.Scene(32, 0.3, sigma=(0.4,)))
    two_node = _flux(jd.Scene(32, 0.3, sigma=(0.4,), biot=(0.0, 0.5)))
    np.testing.assert_allclose(two_node[:, 1], hunt[:, 0], rtol=1e-12)
    assert np.all(two_node[:, 0] == 0.0)


def test_infinite_biot_is_a_lumped_surface_and_an_isolated_core():
    """With K = 0 the surface node is a lumped disk of time constant f_s sigma and the
    core one that never exchanges (sigma = inf): k = f_s k(f_s sigma) + (1 - f_s) k(inf),
    the same collisions in both scenes, so to round-off."""
    f, sigma = 0.5, 0.4
    lumped = _flux(jd.Scene(32, 0.3, sigma=(f * sigma, math.inf)))
    two_node = _flux(jd.Scene(32, 0.3, sigma=(sigma,), biot=(math.inf, f)))
    weight = np.array([f, 1.0 - f])
    np.testing.assert_allclose(two_node @ weight, lumped @ weight, rtol=1e-10)


def test_isothermal_channel_at_infinite_biot_keeps_its_isolated_core():
    """sigma = 0 at Bi = inf: the surface is at the fluid's temperature, the core never
    exchanges, so k = (1 - f_s) k(sigma = inf), to round-off; and the theory says so."""
    f = 0.4
    free = _flux(jd.Scene(32, 0.3, sigma=(math.inf,)))
    two_node = _flux(jd.Scene(32, 0.3, sigma=(0.0,), biot=(math.inf, f)))
    np.testing.assert_allclose(two_node @ np.array([f, 1.0 - f]), (1.0 - f) * free[:, 0],
                               rtol=1e-10)
    assert conductivity_ratio_two_node(math.inf, math.inf, f) == pytest.approx(1.0 - f)


def test_finite_biot_against_the_per_mode_flight_time_theory():
    """k/k_eq16 = sum_i c_i b_i/(1 + BiFo r_i): at Bi = 1, f_s = 0.5 within 3 sem at
    BiFo = 1 and 3 (where the lumped disk's 1/(1 + BiFo) holds too), and the internal
    resistance raises k above the lumped disk's beyond 5 sem."""
    result = jd.simulate(jd.Scene(64, 0.3, bifo=(1.0, 3.0), biot=(1.0, 0.5)), replicas=8,
                         collisions_per_particle=150, equilibrate=20, seed=1, progress=False)
    for entry in result.summary()["conductivity"]:
        k, theory = entry["k_ratio"], entry["theory"]
        assert theory["k_ratio_two_node"] == pytest.approx(
            conductivity_ratio_two_node(entry["bifo"], 1.0, 0.5))
        assert abs(k["mean"] - theory["k_ratio_two_node"]) < 3 * k["sem"] + 0.002, entry
        assert k["mean"] > theory["k_ratio_exponential_flights"] + 5 * k["sem"]


@pytest.mark.parametrize("kw,match", [
    (dict(biot=(1.0, 0.5)), "biot needs thermal channels"),
    (dict(bifo=(1.0,), biot=(1.0, 1.0)), "f_s in .0, 1."),
    (dict(bifo=(1.0,), biot=(-1.0, 0.5)), "Bi in .0, inf."),
    (dict(bifo=(1.0,), biot=(1.0, 0.5), nusselt=(0.6, 0.5)), "does not combine"),
])
def test_bad_biot_input_is_one_line(kw, match):
    with pytest.raises(ValueError, match=match) as err:
        jd.Scene(64, 0.3, **kw)
    assert "\n" not in str(err.value)
