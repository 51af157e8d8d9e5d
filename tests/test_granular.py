"""Rough disks and disks of their own sizes and masses: the laws against the NumPy
oracle collision by collision, closed forms of single collisions, exact limits
that recover Hunt's disks, both layouts, the physics (equipartition, the mixture's
pressure against Jenkins & Mancini) and the one-line errors."""

import math

import jax
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import Status, theory
from jaxdem.ensemble import energies
from jaxdem.reference import reference_run

LAWS = {
    "rough": dict(roughness=0.4, restitution=0.9),
    "perfectly-rough": dict(roughness=1.0),
    "walton": dict(friction=0.1, beta0=0.6, restitution=0.8),
    "binary": dict(diameters="binary:1,1.4,0.5"),
    "binary-walton": dict(diameters="binary:1,1.4,0.5", friction=0.2, beta0=0.4,
                          restitution=0.85, inertia=0.4),
    "uniform-equal-mass": dict(diameters="uniform:0.8,1.6", masses="equal", roughness=0.2),
}


def _total_energy(scene, vel, omega):
    m = scene.disk_masses
    rot = 0.0
    if omega is not None:
        rot = 0.5 * np.sum(jd.ensemble.moments_of_inertia(scene) * np.asarray(omega) ** 2)
    return 0.5 * np.sum(m[:, None] * np.asarray(vel) ** 2) + rot


@pytest.mark.parametrize("n,nu", [(40, 0.4), (20, 0.05)])
@pytest.mark.parametrize("law", list(LAWS))
def test_granular_laws_match_the_oracle_collision_by_collision(law, n, nu):
    """From the engine's state at each collision the oracle -- which solves the
    contact-point compliance system instead of using the closed-form impulse --
    predicts the same pair, interval, velocities and angular velocities; the
    energy the law reports lost is the energy gone, and the virials agree."""
    scene = jd.Scene(n, nu, **LAWS[law])
    state, _ = jd.initial_ensemble(scene, 1, seed=7)
    one = jax.tree_util.tree_map(lambda x: x[0], state)
    chunk = jax.jit(jd.run_chunk(scene))
    beta = scene.beta0 if scene.friction is not None else scene.roughness
    kinds = set()
    for _ in range(100):
        before = one
        one, tally = chunk(one, 1, 10_000)
        spin = None if before.angular_velocity is None else np.asarray(before.angular_velocity)
        ref = reference_run(np.asarray(before.position), np.asarray(before.velocity),
                            scene.box_length, 1, restitution=scene.restitution,
                            diameters=scene.disk_diameters, masses=scene.disk_masses,
                            roughness=scene.roughness if scene.friction is None else beta,
                            friction=scene.friction, beta0=scene.beta0,
                            inertia=scene.inertia, spin=spin)
        assert int(one.status) == Status.OK
        assert tuple(np.asarray(tally.last_pair)) == tuple(ref["pairs"][0])
        assert float(tally.elapsed) == pytest.approx(ref["times"][0], rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(np.asarray(one.velocity), ref["vel"], atol=1e-9)
        if scene.rough:
            np.testing.assert_allclose(np.asarray(one.angular_velocity), ref["spin"],
                                       atol=1e-8)
        e_before = _total_energy(scene, before.velocity, spin)
        e_after = _total_energy(scene, one.velocity, one.angular_velocity)
        if scene.dissipative:
            assert float(tally.energy_lost) == pytest.approx(e_after - e_before, abs=1e-11)
            assert float(one.kinetic_energy) == pytest.approx(e_after, rel=1e-11)
            kinds.add("lossless" if abs(e_after - e_before) < 1e-13 else "lossy")
        else:
            assert e_after == pytest.approx(e_before, rel=1e-12)
        assert float(tally.virial) == pytest.approx(ref["virial"], rel=1e-10)
    if scene.dissipative and law != "perfectly-rough":
        assert "lossy" in kinds


def _contact_frame(out):
    """n (k to p) and t = n turned by +90 degrees at the collision (the chunk ends there)."""
    r = np.diff(np.asarray(out.position), axis=0)[0]
    n = r / np.linalg.norm(r)
    return n, np.array([-n[1], n[0]])


def _pair_state(scene, vk, vp, wk=0.0, wp=0.0):
    """Disk k at (3, 3), p touching it along +x (contact distance sigma): collides at once."""
    sigma = 0.5 * float(np.sum(scene.disk_diameters[:2]))
    pos = np.array([[3.0, 3.0], [3.0 + sigma + 1e-12, 3.0]])
    return jd.init_state(scene, pos, np.array([vk, vp], float),
                         np.array([wk, wp]) if scene.rough else None)


@pytest.mark.parametrize("beta", [-1.0, -0.3, 0.0, 0.5, 1.0])
def test_one_collision_reverses_the_contact_velocities_by_e_and_beta(beta):
    """Closed forms, from the definitions: the contact points' normal relative
    velocity becomes -e times itself and the tangential one -beta times itself;
    momentum is conserved and each disk's angular momentum about the contact point
    (m a t.v + I omega) is too (the impulse acts there)."""
    e, q = 0.7, 0.5
    scene = jd.Scene(2, 2 * math.pi / (4 * 10.0**2), restitution=e, roughness=beta, inertia=q)
    vk, vp, wk, wp = (0.8, 0.3), (-0.6, -0.2), 1.5, -0.4
    state = _pair_state(scene, vk, vp, wk, wp)
    out, tally = jax.jit(jd.run_chunk(scene))(state, 1, 100)
    assert int(tally.collisions) == 1
    v = np.asarray(out.velocity)
    if beta == -1.0:                  # smooth: Hunt's law, no spins carried (they never change)
        assert out.angular_velocity is None
        w = np.array([wk, wp])
    else:
        w = np.asarray(out.angular_velocity)
    a = 0.5
    n, t = _contact_frame(out)
    g = lambda v, w: (v[1] - a * w[1] * t) - (v[0] + a * w[0] * t)
    g0 = g(np.array([vk, vp]), np.array([wk, wp]))
    g1 = g(v, w)
    assert g1 @ n == pytest.approx(-e * (g0 @ n), abs=1e-12)
    assert g1 @ t == pytest.approx(-beta * (g0 @ t), abs=1e-12)
    np.testing.assert_allclose(v.sum(axis=0), np.add(vk, vp), atol=1e-12)
    inertia = q * a * a
    for k, (vi, wi, side) in enumerate([(vk, wk, 1.0), (vp, wp, -1.0)]):
        # angular momentum about the contact point r_c: (x - r_c) x m v + I omega,
        # x - r_c = -a n for k and +a n for p, and (-+a, 0) x v = -+a v_y
        cross = lambda u: n[0] * u[1] - n[1] * u[0]          # n x u
        before = -side * a * cross(vi) + inertia * wi
        after = -side * a * cross(v[k]) + inertia * w[k]
        assert after == pytest.approx(before, abs=1e-12)


def test_walton_sliding_contact_takes_mu_times_the_normal_impulse():
    """A glancing impact slides: |J_t| = mu |J_n| exactly; a head-on one with a small
    tangential velocity sticks and takes beta0."""
    e, mu, beta0 = 0.9, 0.15, 0.5
    scene = jd.Scene(2, 2 * math.pi / (4 * 10.0**2), restitution=e, friction=mu, beta0=beta0)
    step = jax.jit(jd.run_chunk(scene))
    # glancing: large tangential relative velocity, small normal one -> sliding
    out, _ = step(_pair_state(scene, (0.2, 1.0), (-0.2, -1.0)), 1, 100)
    n, t = _contact_frame(out)
    dv = np.asarray(out.velocity)[0] - np.array([0.2, 1.0])     # = J / m on k
    assert abs(dv @ t) == pytest.approx(mu * abs(dv @ n), rel=1e-12)
    # nearly head-on: sticks, the tangential contact velocity becomes -beta0 times itself
    out, _ = step(_pair_state(scene, (1.0, 0.05), (-1.0, -0.05)), 1, 100)
    n, t = _contact_frame(out)
    v, w = np.asarray(out.velocity), np.asarray(out.angular_velocity)
    g_t = (v[1] - v[0]) @ t - 0.5 * (w[0] + w[1])
    g_t0 = np.array([-2.0, -0.1]) @ t
    assert g_t == pytest.approx(-beta0 * g_t0, rel=1e-12)


def test_smooth_unit_limits_take_hunts_collisions():
    """beta = -1 compiles Hunt's law; Walton with mu = 0 is smooth (spins never
    change); diameters all 1 with equal masses (the sized path) take the same
    collisions as Hunt's scene from the same state (to round-off: XLA fuses the
    general law's arithmetic differently, and chaos grows the ulps)."""
    assert jd.EngineConfig.from_scene(jd.Scene(32, 0.3, roughness=-1.0)).law is jd.law.ELASTIC
    n, nu = 32, 0.3
    hunt = jd.Scene(n, nu, restitution=0.9)
    state, _ = jd.initial_ensemble(hunt, 1, seed=2)
    a = jax.tree_util.tree_map(lambda x: x[0], state)
    variants = [jd.Scene(n, nu, restitution=0.9, friction=0.0, beta0=0.7),
                jd.Scene(n, nu, restitution=0.9, diameters=(1.0,) * n, masses="equal")]
    others = []
    for scene in variants:
        b = jd.init_state(scene, np.asarray(a.position), np.asarray(a.velocity),
                          np.linspace(-1, 1, n) if scene.rough else None)
        others.append((jax.jit(jd.run_chunk(scene)), b))
    step = jax.jit(jd.run_chunk(hunt))
    spins0 = np.linspace(-1, 1, n)
    for _ in range(120):
        a, ta = step(a, 1, 10_000)
        for i, (other_step, b) in enumerate(others):
            b, tb = other_step(b, 1, 10_000)
            others[i] = (other_step, b)
            assert tuple(np.asarray(tb.last_pair)) == tuple(np.asarray(ta.last_pair))
            assert float(tb.elapsed) == pytest.approx(float(ta.elapsed), rel=1e-9, abs=1e-12)
    for _, b in others:
        np.testing.assert_allclose(np.asarray(b.velocity), np.asarray(a.velocity), atol=1e-9)
    np.testing.assert_array_equal(np.asarray(others[0][1].angular_velocity), spins0)


def test_perfectly_rough_elastic_disks_conserve_energy_and_reach_equipartition():
    """e = beta = 1 conserves energy exactly, and the rotational temperature reaches
    equipartition with the translational one -- exact statistical mechanics, not
    the kinetic theory under test elsewhere: at fixed energy and zero momentum the
    2N - 2 translational and N rotational degrees of freedom share the energy
    equally, so psi = (N - 1)/N T, psi_rot = T and psi_rot/psi = N/(N - 1) (1.067 at
    N = 16, measured 1.068 +- 0.008; 1 would be 9 sem off)."""
    scene = jd.Scene(16, 0.2, roughness=1.0, spin_ratio=0.0)
    state, _ = jd.initial_ensemble(scene, 4, seed=3)
    tr0, rot0 = energies(state)
    assert np.all(rot0 == 0)
    state, _ = jd.batched(jd.run_chunk(scene))(state, np.int32(8 * 200), np.int32(10**6))
    tr, rot = energies(state)
    np.testing.assert_allclose(tr + rot, tr0, rtol=1e-10)
    assert np.mean(rot / tr) > 0.35        # the spins took their share (0.53 at equipartition)
    summary = jd.simulate(jd.Scene(16, 0.2, roughness=1.0), replicas=32,
                          collisions_per_particle=400, seed=2, progress=False).summary()
    ratio = summary["rotational_ratio"]
    assert abs(ratio["mean"] - 16 / 15) < 4 * ratio["sem"], ratio
    assert summary["rotational_temperature"]["mean"] > 0


def test_binary_mixture_pressure_matches_jenkins_mancini(tmp_path):
    """50:50 mixture of diameters 1 and 1.4 (masses as the areas), the study's quick
    mode: the measured compressibility factor and collision frequency against
    Jenkins & Mancini's contact values at nu = 0.2 and 0.4 (measured within 1.3
    sem at N = 256; allowance 4 sem plus 1 %).  Equal-mass theory, or the contact
    distance 1 for every pair, misses by 5-40 %."""
    import jaxdem.mixtures  # noqa: F401 (the study module: jd.mixtures)

    assert jd.mixtures.main(["--quick", "--out", str(tmp_path)]) == 0
    import csv

    with open(tmp_path / "mixtures.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 and (tmp_path / "mixtures.png").exists()
    for r in rows:
        assert r["status"] == "ok:16"
        for key in ("pressure", "collision_frequency"):
            value, sem, th = (float(r[k]) for k in (key, f"{key}_sem", f"{key}_theory"))
            assert abs(value - th) < 4 * sem + 0.01 * th, (r["nu"], key, value, sem, th)
    summary = jd.simulate(jd.Scene(64, 0.2, diameters="binary:1,1.4,0.5"), replicas=2,
                          collisions_per_particle=10, progress=False).summary()
    assert summary["theory"]["species"]["fraction"] == [0.5, 0.5]


@pytest.mark.parametrize("kw,message", [
    (dict(roughness=1.5), "roughness"),
    (dict(friction=-0.1, beta0=0.3), "friction"),
    (dict(friction=0.2), "beta0"),
    (dict(beta0=0.2), "friction"),
    (dict(inertia=0.0), "inertia"),
    (dict(spin_ratio=-1.0), "spin_ratio"),
    (dict(diameters="binary:1,-1.4,0.5"), "diameters"),
    (dict(diameters="binary:1,1.4"), "diameters"),
    (dict(diameters=(1.0, 2.0)), "diameters"),
    (dict(diameters="uniform:0,2"), "diameters"),
    (dict(masses=(2.0,) * 16), "masses need diameters"),
    (dict(diameters="binary:1,1.4,0.5", masses=(1.0,)), "masses"),
    (dict(diameters="binary:1,1.4,0.5", bifo=(1.0,)), "thermal"),
    (dict(roughness=0.5, bifo=(1.0,)), "thermal channels need a gas in a steady state"),
    (dict(restitution=0.9, sigma=(2.0,)), "thermal channels need a gas in a steady state"),
])
def test_bad_values_get_one_line_errors_before_anything_compiles(kw, message):
    with pytest.raises(ValueError, match=message) as info:
        jd.Scene(16, 0.3, **kw)
    assert "\n" not in str(info.value)


def test_a_mixture_that_does_not_fit_its_box_is_refused():
    with pytest.raises(ValueError, match="largest diameter"):
        jd.Scene(4, 0.3, diameters="binary:1,3,0.75")


def test_mixture_theory_reduces_to_one_species():
    for nu in (0.1, 0.4, 0.6):
        assert float(theory.mixture_compressibility(nu, [1.0], [1.0])) == pytest.approx(
            float(theory.compressibility_factor(nu)), rel=1e-12)
        assert float(theory.mixture_collision_frequency(nu, [1.0], [1.0], [1.0])) == \
            pytest.approx(float(theory.collision_frequency(nu)), rel=1e-12)
        g = np.asarray(theory.mixture_contact_values(nu, [1.0, 1.0], [0.3, 0.7]))
        np.testing.assert_allclose(g, float(theory.contact_value(nu)), rtol=1e-12)


def test_rough_theory_limits():
    # smooth: no coupling, the smooth cooling rate
    assert float(theory.rough_temperature_ratio(0.8, -1.0)) == 0.0
    assert float(theory.rough_cooling_rate(0.8, -1.0)) == pytest.approx(
        float(theory.cooling_rate_per_collision(0.8)), rel=1e-12)
    # elastic perfectly rough: equipartition and no cooling, for any q
    for q in (0.25, 0.5, 1.0):
        assert float(theory.rough_temperature_ratio(1.0, 1.0, q)) == pytest.approx(1.0, rel=1e-12)
        assert float(theory.rough_cooling_rate(1.0, 1.0, q)) == pytest.approx(0.0, abs=1e-12)
        # with N disks at zero momentum: the exact equipartition ratio N/(N - 1)
        assert float(theory.rough_temperature_ratio(1.0, 1.0, q, n_disks=16)) == \
            pytest.approx(16 / 15, rel=1e-12)


def test_cli_flags_and_a_diameter_column(tmp_path, capsys):
    """--diameters/--roughness/--cooling reach the JSON (cooling with psi_rotational
    and the rough theory); --positions with a third column gives each disk its
    diameter; bad values exit 2 with one line."""
    import json

    from jaxdem import initial
    from jaxdem.cli import main

    rc = main(["simulate", "--n", "32", "--nu", "0.1", "--replicas", "4", "--collisions", "40",
               "--roughness", "0.5", "--restitution", "0.9", "--cooling", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    c = summary["cooling"]
    assert len(c["psi_rotational"]) == len(c["psi"]) and c["psi_rotational"][-1] > 0
    assert c["theory"]["rotational_ratio"] == pytest.approx(
        float(theory.rough_temperature_ratio(0.9, 0.5)))
    scene = jd.Scene(32, 0.3, diameters="uniform:0.9,1.3")
    pos = initial.initial_positions(32, scene.box_length, np.random.default_rng(1),
                                    scene.disk_diameters)
    path = tmp_path / "pos.csv"
    np.savetxt(path, np.column_stack([pos, scene.disk_diameters]) * 2.0, delimiter=",")
    rc = main(["simulate", "--n", "32", "--nu", "0.3", "--replicas", "2", "--collisions", "20",
               "--positions", str(path), "--diameter", "2", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["theory"]["model"].startswith("Jenkins & Mancini")
    assert summary["box_length"] == pytest.approx(scene.box_length, rel=1e-12)
    for flags, name in [(["--friction", "0.3"], "beta0"), (["--inertia", "2"], "inertia"),
                        (["--diameters", "binary:1,0,0.5"], "diameters")]:
        rc = main(["simulate", "--n", "32", "--nu", "0.3", "--collisions", "5"] + flags)
        err = capsys.readouterr().err.strip()
        assert rc == 2 and name in err and "\n" not in err
