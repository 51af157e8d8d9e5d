"""A vibrating floor (walls="vibrated:A:F", a vibrated bed): the engine against the
NumPy oracle (which finds the floor contacts by sampling, independently of the
engine's isolation of the roots), event by event; the contact time against closed
forms and the oracle; the bouncing ball's period-one orbit (closed form) kept and
found again; the exact energy and momentum balances of a chunk; batched replicas;
a vibrated bed through simulate and the command line; bad input."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdem as jd
from jaxdem import Status, initial_ensemble, space
from jaxdem.cli import main as cli_main
from jaxdem.ensemble import energies
from jaxdem.observers.walls import FIELDS
from jaxdem.reference import _vibrating_floor_times, reference_run
from layouts import batched_and_one_by_one


def _one(scene, seed):
    state, _ = initial_ensemble(scene, 1, seed=seed)
    return jax.tree_util.tree_map(lambda x: x[0], state)


def _oracle(scene, before):
    """The oracle's next collision from the engine's state ``before`` (its wall numbers
    and the floor's phase in the replica's own units)."""
    w = np.asarray(before.walls, np.float64)
    spin = None if before.angular_velocity is None else np.asarray(before.angular_velocity)
    return reference_run(np.asarray(before.position), np.asarray(before.velocity),
                         scene.box_length, 1, restitution=scene.restitution,
                         restitution_threshold=float(w[4]) if scene.restitution_threshold
                         else None, diameters=scene.disk_diameters, masses=scene.disk_masses,
                         roughness=scene.roughness, inertia=scene.inertia, spin=spin,
                         walls=True, wall_restitution=scene.wall_restitution,
                         wall_roughness=scene.wall_roughness, gravity=float(w[3]),
                         vibration=(float(w[7]), float(w[8]), float(before.wall_phase)))


# a bed under gravity (inelastic disks and floor, Gamma ~ 4); a gas with no gravity
# (elastic, the floor only pumps energy in); a heavy shaking of rough disks on a rough
# floor with a restitution threshold (Gamma ~ 6, contacts at any phase)
CASES = [(20, 0.1, dict(walls="vibrated:0.3:0.4", gravity=0.5, restitution=0.9,
                        wall_restitution=0.9)),
         (16, 0.05, dict(walls="vibrated:0.2:0.6")),
         (24, 0.2, dict(walls="vibrated:1.0:0.5", gravity=1.5, restitution=0.9,
                        wall_restitution=0.8, restitution_threshold=0.05, roughness=0.3,
                        wall_roughness=0.4))]


def _step_against_the_oracle(scene, steps=80):
    """One chunk per collision from a fresh state, each checked against the oracle run
    from the state before it; returns the floor contacts seen."""
    one = _one(scene, 5)
    chunk = jax.jit(jd.run_chunk(scene))
    floor = 0
    for _ in range(steps):
        before = one
        one, tally = chunk(one, 1, 10_000)
        ref = _oracle(scene, before)
        walls = np.asarray(tally.walls)
        assert int(walls[0]) == int(np.sum(ref["wall_kinds"] == 0))
        assert int(walls[1]) == int(np.sum(ref["wall_kinds"] == 1))
        floor += int(walls[0])
        assert tuple(np.asarray(tally.last_pair)) == tuple(ref["pairs"][0])
        assert float(tally.elapsed) == pytest.approx(ref["times"][0], rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(np.asarray(one.velocity), ref["vel"], atol=1e-9)
        np.testing.assert_allclose(np.asarray(one.position), ref["pos"], atol=1e-9)
        if one.angular_velocity is not None:
            np.testing.assert_allclose(np.asarray(one.angular_velocity), ref["spin"], atol=1e-9)
        gap = abs(float(one.wall_phase) - ref["wall_phase"])
        assert min(gap, 2 * math.pi - gap) < 1e-9
        assert int(one.status) == Status.OK
    w = np.asarray(one.walls, np.float64)
    floor_height = w[7] * (1.0 + math.sin(float(one.wall_phase)))
    y = np.asarray(one.position)[:, 1]
    assert np.all(y >= floor_height + 0.5 * scene.disk_diameters - 1e-9)
    return floor


@pytest.mark.parametrize("n, nu, kw", CASES)
def test_every_collision_and_floor_contact_matches_the_oracle(n, nu, kw):
    """From the engine's state before each collision the oracle finds the same wall
    contacts on the way, the same pair and interval, the same velocities, positions
    and spins after it, and the floor at the same phase; floor contacts were among
    them."""
    assert _step_against_the_oracle(jd.Scene(n, nu, **kw)) >= 6


def test_a_vibrated_bed_with_cells_takes_the_oracle_collisions():
    """A cell grid over a dense bed on the vibrating floor (escapes along y on the
    parabola): every collision and wall contact is the oracle's."""
    scene = jd.Scene(60, 0.4, walls="vibrated:0.3:0.4", gravity=0.5, restitution=0.9,
                     restitution_threshold=1e-3, neighbours="cells")
    assert scene.cells and scene.cell_grid.per_side >= 5
    assert _step_against_the_oracle(scene, steps=60) >= 5


def test_the_floor_contact_time_has_the_closed_forms():
    """vibrating_floor_time against cases solved by hand, and against the oracle's
    sampled roots for random flights (heights, speeds, phases, amplitudes,
    frequencies and gravities)."""
    t_of = jax.jit(space.vibrating_floor_time)
    f = lambda *a: float(t_of(*map(jnp.asarray, a)))
    A, w = 0.5, 2.0
    # no gravity, a disk at rest at height 1.5 A over the floor rising from mid-height:
    # A (1 + sin(w t)) = 1.5 A first at w t = pi / 6
    assert f(1.5 * A, 0.0, 0.0, A, w, 0.0, math.pi / w) == pytest.approx(
        math.pi / (6 * w), rel=1e-13)
    # ... and the same with the search stopped short of it: none
    assert f(1.5 * A, 0.0, 0.0, A, w, 0.0, 0.9 * math.pi / (6 * w)) == math.inf
    # a disk falling at v onto a floor at rest at its lowest point (phase -pi/2, A
    # tiny so the floor barely moves): h / v as for a wall at rest
    assert f(0.3, -1.5, 0.0, 1e-12, w, -0.5 * math.pi, 1.0) == pytest.approx(0.2, rel=1e-9)
    # just bounced off the floor (touching, rising faster than it): not found again,
    # but its fall back under gravity is (a bounce lasting ~ 2 v_rel / g_eff)
    theta, g = 0.3, 1.0
    floor_v = A * w * math.cos(theta)
    height = A * (1 + math.sin(theta))
    back = f(height, floor_v + 0.2, g, A, w, theta, 2 * math.pi / w)
    assert 0.1 < back < 2 * math.pi / w
    sampled = _vibrating_floor_times(np.array([height + 0.5]), np.array([floor_v + 0.2]),
                                     np.array([0.5]), g, (A, w, theta), 0.0, 2 * math.pi / w)
    assert back == pytest.approx(float(sampled[0]), rel=1e-10)
    # touching and approaching the floor: now
    assert f(height - 1e-14, floor_v - 0.3, g, A, w, theta, 1.0) == 0.0
    rng = np.random.default_rng(7)
    m = 1500
    height = rng.uniform(0.0, 3.0, m)
    v = rng.normal(0.0, 1.0, m)
    g = rng.choice([0.0, 0.3, 2.0], m)
    amp = rng.uniform(0.1, 1.0, m)
    omega = rng.uniform(0.5, 6.0, m)
    phase = rng.uniform(0.0, 2 * math.pi, m)
    floor0 = amp * (1 + np.sin(phase))
    keep = height > floor0 + 1e-3              # every disk above the floor now
    height, v, g, amp, omega, phase = (a[keep] for a in (height, v, g, amp, omega, phase))
    limit = 2 * math.pi / omega
    ours = np.asarray(t_of(height, v, g, amp, omega, phase, limit))
    theirs = np.array([_vibrating_floor_times(np.array([h + 0.5]), np.array([u]),
                                              np.array([0.5]), gi, (a, om, ph), 0.0, lim)[0]
                       for h, u, gi, a, om, ph, lim in zip(height, v, g, amp, omega, phase,
                                                          limit)])
    theirs = np.where(theirs <= limit, theirs, np.inf)
    assert np.array_equal(np.isinf(ours), np.isinf(theirs))
    hit = np.isfinite(ours)
    assert hit.sum() > 300
    np.testing.assert_allclose(ours[hit], theirs[hit], rtol=1e-10, atol=1e-12)


def _bouncer(g, amplitude, omega, restitution):
    """One event of a single disk over a vibrating floor, taken through the channel's
    own disk_event and apply_disk_event (what the event loop calls): (y, v, theta)
    just after it -> (time, kind, y, v, theta)."""
    channel = space.Channel(gravity=True, conserves_energy=False, disk_event_kinds=5,
                            vibrates=True)
    walls = jnp.array([restitution, -1.0, 0.0, g, 0.0, 0.0, 0.5, amplitude, omega])

    @jax.jit
    def step(y, v, theta):
        geometry = channel.geometry(jnp.asarray(40.0), 1.0, walls)._replace(wall_phase=theta)
        t, kind = channel.disk_event(geometry, 0.0, y, 0.0, v, 0.0, 0.5, 1e-9)
        y, v = y + (v - 0.5 * g * t) * t, v - g * t
        theta = jnp.mod(theta + omega * t, 2 * math.pi)
        zero = jnp.zeros_like(y)
        kick = channel.apply_disk_event(geometry._replace(wall_phase=theta), kind, zero, y,
                                        zero, v)
        return t, kind, y, v + kick.dvy, theta

    return step


def test_the_bouncing_ball_keeps_and_finds_its_period_one_orbit():
    """A ball on a floor y_w = A (1 + sin theta) under gravity g, restitution e: on the
    period-one orbit it leaves every impact at u = g T / 2 (a flight from the floor's
    height back to it lasting one period T = 2 pi / omega) and arrives at -u, so
    u = v_w - e (-u - v_w) fixes the floor's speed v_w = u (1 - e) / (1 + e), hence
    cos theta* = pi (1 - e) / ((1 + e) Gamma), Gamma = A omega^2 / g.  Started on it,
    the ball stays on it to round-off; started 5 % off, it returns to it (the orbit
    is stable for Gamma below ~1.53 at e = 0.5; 1.3 here)."""
    g, e, omega, gamma = 1.0, 0.5, 2.0, 1.3
    amplitude = gamma * g / omega ** 2
    period, u = 2 * math.pi / omega, math.pi * g / omega
    theta_star = math.acos(math.pi * (1 - e) / ((1 + e) * gamma))
    step = _bouncer(g, amplitude, omega, e)
    for start, tolerance in ((1.0, 1e-9), (1.05, 1e-7)):
        y, v, theta = amplitude * (1 + math.sin(theta_star)) + 0.5, start * u, theta_star
        clock, last, impacts = 0.0, 0.0, []
        for _ in range(300):
            t, kind, y, v, theta = step(y, v, theta)
            clock += float(t)
            assert int(kind) in (space.WALL_BOTTOM, space.DISK_HORIZON)
            if int(kind) == space.WALL_BOTTOM:
                impacts.append((clock - last, float(theta), float(v)))
                last = clock
        impacts = np.array(impacts)
        assert len(impacts) >= 150
        if start == 1.0:
            np.testing.assert_allclose(impacts[:, 0], period, atol=1e-9)
        flight, phase, leaving = impacts[-10:].T
        np.testing.assert_allclose(phase, theta_star, atol=tolerance)
        np.testing.assert_allclose(leaving, u, atol=tolerance)
        np.testing.assert_allclose(flight, period, atol=tolerance)


def test_a_vibrated_chunk_balances_momentum_energy_and_the_wall_virial_exactly():
    """Over one chunk, to round-off: the gas's momentum changes by the walls'
    impulses; its kinetic energy by the pairs' loss plus the walls' work (the floor
    heats the gas: the work is positive); and d(sum m y v_y) = int sum m v_y^2 dt +
    sum_pairs r_y dp_y + sum_walls y dp_y with the floor's contacts at its own height."""
    scene = jd.Scene(40, 0.3, walls="vibrated:0.5:1.0", wall_restitution=0.9,
                     wall_roughness=0.2, restitution=0.8, stress=True)
    state, _ = initial_ensemble(scene, 3, seed=4)
    out, tally = jax.jit(jax.vmap(jd.run_chunk(scene), in_axes=(0, None, None)))(
        state, 3000, 1_000_000)
    assert np.all(np.asarray(out.status) == Status.OK)
    w = {f: np.asarray(tally.walls, np.float64)[:, i] for i, f in enumerate(FIELDS)}
    assert np.all(w["contacts_bottom"] > 50) and np.all(w["contacts_top"] > 50)
    v0, v1 = np.asarray(state.velocity), np.asarray(out.velocity)
    np.testing.assert_allclose(v1.sum(axis=1)[:, 0] - v0.sum(axis=1)[:, 0],
                               w["px_bottom"] + w["px_top"], atol=1e-9)
    np.testing.assert_allclose(v1.sum(axis=1)[:, 1] - v0.sum(axis=1)[:, 1],
                               w["py_bottom"] + w["py_top"], atol=1e-9)
    e0, e1 = energies(state)[0], energies(out)[0]
    lost = np.asarray(tally.energy_lost, np.float64)
    np.testing.assert_allclose(e1 - e0, lost + w["work"], rtol=0, atol=1e-9 * e0.max())
    assert np.all(lost < 0) and np.all(w["work"] > 0)
    g0 = np.sum(np.asarray(state.position)[..., 1] * v0[..., 1], axis=1)
    g1 = np.sum(np.asarray(out.position)[..., 1] * v1[..., 1], axis=1)
    kinetic_yy = np.asarray(tally.stress_kinetic, np.float64)[:, 1]
    collisional_yy = np.asarray(tally.stress_collisional, np.float64)[:, 1]
    np.testing.assert_allclose(g1 - g0, kinetic_yy + collisional_yy + w["virial_y"],
                               rtol=0, atol=1e-8 * np.abs(kinetic_yy).max())


def test_batched_vibrated_replicas_equal_replicas_run_one_by_one():
    """To round-off (1e-10 over 40 collisions; the two layouts may fuse the floor's
    polynomial and trigonometric terms differently), with the same wall contacts."""
    scene = jd.Scene(30, 0.3, walls="vibrated:0.4:0.5", wall_restitution=0.8,
                     restitution=0.9, gravity=0.5)
    batched, tb, ones = batched_and_one_by_one(scene, 3, 40)
    for r, (one, t) in enumerate(ones):
        np.testing.assert_allclose(np.asarray(one.velocity), np.asarray(batched.velocity[r]),
                                   atol=1e-10)
        np.testing.assert_array_equal(np.asarray(t.walls)[:2], np.asarray(tb.walls[r])[:2])
        assert float(one.wall_phase) == pytest.approx(float(batched.wall_phase[r]), abs=1e-10)


#: A shaken inelastic bed (Gamma = 4): shared by the simulate and command-line tests.
BED = dict(n_disks=40, solid_fraction=0.1, walls="vibrated:0.4:0.5", gravity=1.0,
           restitution=0.9, wall_restitution=0.9, restitution_threshold=0.02, profiles=8)


def test_a_vibrated_bed_is_steady_and_carries_its_weight_on_every_device():
    """A bed shaken from below, through simulate, on every local device (the replicas
    sharded over them where there are several): every replica stays OK; the floor
    heats the gas (positive wall power); the momentum balance of a steady state
    holds, the floor's mean force minus the top wall's equals the weight N m g per
    length (sigma_b - sigma_t = N g / (L psi) in m psi/d, within 4 sem); the bed is
    densest near the floor and thins out above it."""
    scene = jd.Scene(**BED)
    result = jd.simulate(scene, replicas=8, collisions_per_particle=100, equilibrate=100,
                         seed=1)
    assert np.all(np.asarray(result.final_state.status) == Status.OK)
    pr = result.per_replica
    assert np.all(pr["wall_power"] > 0)
    g = np.asarray(result.final_state.walls, np.float64)[:, 3]     # each replica's units
    weight = scene.n_disks * g / (scene.box_length * pr["granular_temperature"])
    excess = pr["wall_normal_stress_bottom"] - pr["wall_normal_stress_top"] - weight
    sem = np.std(excess, ddof=1) / math.sqrt(excess.size)
    assert abs(excess.mean()) < 4 * sem
    assert sem < 0.05 * weight.mean()
    density = pr["profile_solid_fraction"].mean(axis=0)
    assert np.argmax(density) <= 2 and density[-1] < 0.1 * density.max()


def test_a_vibrated_bed_stopped_and_resumed_repeats_bit_for_bit(tmp_path):
    """The floor's phase rides in the state, hence in the checkpoint: a run split at a
    chunk and resumed is the run done in one go."""
    scene = jd.Scene(**BED)
    kw = dict(replicas=8, collisions_per_particle=30, equilibrate=10, seed=3,
              chunk_seconds=0.001)
    whole = jd.simulate(scene, **kw).summary()
    path = tmp_path / "run.npz"
    part = jd.simulate(scene, **kw, checkpoint=str(path), stop_after_chunks=2)
    assert part.summary()["partial"]
    resumed = jd.simulate(resume=str(path)).summary()
    for key in ("walls", "profiles", "granular_temperature", "collisions_total"):
        assert resumed[key] == whole[key]


@pytest.mark.parametrize("kw, match", [
    (dict(walls="vibrated:0.5"), "vibrated:A:F"),
    (dict(walls="vibrated"), "walls must be"),
    (dict(walls="vibrated:a:1"), "amplitude A .* must be a number"),
    (dict(walls="vibrated:0.5:-1"), "frequency F .* must be finite and > 0"),
    (dict(walls="vibrated:0:1"), "amplitude A .* must be finite and > 0"),
    (dict(walls="vibrated:inf:1"), "amplitude A .* must be finite and > 0"),
    (dict(walls="vibrated:0.5:nan"), "frequency F .* must be finite and > 0"),
    (dict(walls="vibrated:3:1"), "leaves no room"),
])
def test_bad_vibrating_floors_are_refused_before_compiling(kw, match):
    with pytest.raises(ValueError, match=match):
        jd.Scene(16, 0.3, **kw)


def test_user_positions_below_the_floor_are_refused():
    scene = jd.Scene(2, 0.05, walls="vibrated:0.5:1")
    with pytest.raises(ValueError, match="overlaps a wall"):
        # the floor starts at mid-height A = 0.5: a centre at 0.8 is 0.2 d inside it
        initial_ensemble(scene, 1, positions=np.array([[1.0, 0.8], [2.0, 2.0]]))


def test_cli_runs_a_vibrated_bed_and_writes_the_walls_key(tmp_path):
    out = tmp_path / "run"
    code = cli_main(["simulate", "--n", "40", "--nu", "0.1", "--replicas", "8",
                     "--collisions", "20", "--equilibrate", "20", "--walls", "vibrated:0.4:0.5",
                     "--gravity", "1", "--restitution", "0.9", "--wall-restitution", "0.9",
                     "--restitution-threshold", "0.02", "--profiles", "8", "--out", str(out)])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["provenance"]["scene"]["walls"] == "vibrated:0.4:0.5"
    walls = summary["walls"]
    assert walls["kind"] == "vibrated" and walls["amplitude"] == 0.4
    assert walls["frequency"] == 0.5
    assert walls["peak_acceleration"] == pytest.approx(0.4 * math.pi ** 2, rel=1e-12)
    assert walls["power"]["mean"] > 0


def test_vibrated_bed_study_quick_mode_writes_its_tables(tmp_path):
    """scripts/vibrated_bed.py --quick: its tables, profiles and figure, every replica
    OK, the temperature and height growing with the floor's speed, and the power law
    fitted with a finite error."""
    import csv

    from jaxdem import vibrated_bed

    assert vibrated_bed.main(["--quick", "--out", str(tmp_path)]) == 0
    for name in ("vibrated_bed.csv", "vibrated_bed.md", "vibrated_bed_profiles.csv",
                 "vibrated_bed.png", "vibrated_bed_rise.csv"):
        assert (tmp_path / name).exists()
    # the rise table is jaxdem fit's input: the power law through its three points
    data = jd.fit.read_fit_csv(tmp_path / "vibrated_bed_rise.csv")
    assert data["x"].size == 3 and np.all(data["yerr"] > 0)
    law = jd.fit.fit("power_law", data["x"], data["y"], data["yerr"])
    assert law.converged and law.params[1] > 0
    rows = list(csv.DictReader(open(tmp_path / "vibrated_bed.csv")))
    assert len(rows) == 3 and all(r["status"] == "ok:8" for r in rows)
    temperature = [float(r["temperature"]) for r in rows]
    height = [float(r["centre_height"]) for r in rows]
    assert temperature[2] > temperature[1] > temperature[0] > 0
    assert height[2] > height[1] > height[0] > 0
    # at rest, 40 disks in rows of floor(L) = 17 (L = 17.7): 17 at 1/2, 17 at 1/2 +
    # sqrt(3)/2, 6 at 1/2 + sqrt(3)
    assert float(rows[0]["rest_height"]) == pytest.approx(
        0.5 + (17 * math.sqrt(3) / 2 + 6 * math.sqrt(3)) / 40, rel=1e-12)
    assert [a for a, _ in vibrated_bed.local_exponents([1.0, 2.0], [3.0, 12.0], [0.1, 0.1])] \
        == pytest.approx([2.0], rel=1e-12)
    alpha, sem = vibrated_bed.scaling_exponent(
        [float(r["peak_speed"]) for r in rows], temperature,
        [float(r["temperature_sem"]) for r in rows])
    assert math.isfinite(alpha) and 0 < sem < 1
    # the fit itself, on exact power laws: the exponent back
    assert vibrated_bed.scaling_exponent([1.0, 2.0, 4.0], [3.0, 3.0 * 2 ** 1.4,
                                                           3.0 * 4 ** 1.4],
                                         [0.1, 0.2, 0.3])[0] == pytest.approx(1.4, rel=1e-12)
