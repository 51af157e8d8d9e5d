"""Tests of the NumPy reference (jaxdem/reference.py) itself, against hand derivations."""

import math

import numpy as np
import pytest

from jaxdem.reference import pair_collision_time, reference_run


def test_head_on():
    L = 10.0
    pos = np.array([[1.0, 1.0], [4.0, 1.0]])
    vel = np.array([[1.0, 0.0], [-1.0, 0.0]])
    out = reference_run(pos, vel, L, 1)
    # gap between centres 3, contact at 1, closing speed 2 -> t = 1
    assert out["times"][0] == pytest.approx(1.0, abs=1e-14)
    assert out["pairs"].tolist() == [[0, 1]]
    np.testing.assert_allclose(out["vel"], [[-1.0, 0.0], [1.0, 0.0]], atol=1e-14)
    np.testing.assert_allclose(out["pos"], [[2.0, 1.0], [3.0, 1.0]], atol=1e-14)
    assert out["virial"] == pytest.approx(2.0, abs=1e-14)  # |r.v| = |(1,0).(-2,0)|
    assert out["contact_dist"][0] == pytest.approx(1.0, abs=1e-12)


def test_pair_collision_time_analytic():
    assert pair_collision_time([3.0, 0.0], [-2.0, 0.0]) == pytest.approx(1.0)
    assert pair_collision_time([3.0, 0.0], [2.0, 0.0]) == math.inf  # receding
    assert pair_collision_time([3.0, 0.0], [0.0, 0.0]) == math.inf  # at rest
    assert pair_collision_time([0.5, 0.0], [-1.0, 0.0]) == 0.0  # overlap, approaching
    assert pair_collision_time([0.5, 0.0], [1.0, 0.0]) == math.inf  # overlap, receding
    # vectorised over leading axes
    t = pair_collision_time(np.array([[[3.0, 0.0]], [[0.0, 5.0]]]), np.array([[[-1.0, 0.0]], [[0.0, -2.0]]]))
    assert t.shape == (2, 1)
    np.testing.assert_allclose(t[:, 0], [2.0, 2.0])


def test_oblique_collision_velocity_update():
    # Contact normal along (1,1)/sqrt2; both disks share a tangential drift so the
    # relative velocity is purely normal and the contact normal stays n.
    # Equal masses: normal components exchanged, tangential components kept.
    L = 10.0
    s = 1.0 / math.sqrt(2.0)
    n = np.array([s, s])
    drift = np.array([0.3, -0.3])
    pos = np.array([[3.0, 3.0], [3.0 + 2 * s, 3.0 + 2 * s]])  # 2 apart along n
    vel = np.array([[1.0, 1.0], [0.0, 0.0]]) + drift
    out = reference_run(pos, vel, L, 1)
    # closing speed sqrt2 along n, gap 2 -> 1: t = 1/sqrt2
    assert out["times"][0] == pytest.approx(s, rel=1e-14)
    r = out["pos"][1] - out["pos"][0]
    np.testing.assert_allclose(r, n, atol=1e-12)
    np.testing.assert_allclose(out["vel"], [drift, drift + [1.0, 1.0]], atol=1e-14)
    assert out["virial"] == pytest.approx(math.sqrt(2.0), rel=1e-14)


def test_collision_through_periodic_image():
    L = 5.0
    pos = np.array([[1.0, 2.5], [3.0, 2.5]])
    vel = np.array([[-1.0, 0.0], [1.0, 0.0]])  # moving apart directly
    # through the boundary the centres are L - 2 = 3 apart, closing at 2 -> t = 1
    assert pair_collision_time(pos[1] - pos[0], vel[1] - vel[0]) == math.inf
    assert pair_collision_time(pos[1] - pos[0] - [L, 0.0], vel[1] - vel[0]) == pytest.approx(1.0)
    out = reference_run(pos, vel, L, 1)
    assert out["times"][0] == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(out["pos"], [[0.0, 2.5], [4.0, 2.5]], atol=1e-14)
    np.testing.assert_allclose(out["vel"], [[1.0, 0.0], [-1.0, 0.0]], atol=1e-14)
    assert out["contact_dist"][0] == pytest.approx(1.0, abs=1e-12)
    assert np.all((out["pos"] >= 0) & (out["pos"] < L))


def test_grazing():
    eps = 1e-6
    for h in (1.0 - eps, 1.0 + eps):
        t = pair_collision_time([4.0, h], [-1.0, 0.0])
        if h < 1.0:
            assert t == pytest.approx(4.0 - math.sqrt(1.0 - h * h), rel=1e-14)
        else:
            assert t == math.inf

    # Full run, L = 12: disk 0 moves along y = 5 past disk 1 (offset h in y)
    # and then hits disk 2 at x = 9 (contact at x0 = 8, t = 6).
    L = 12.0
    for h, first_pair, first_t in (
        (1.0 - eps, [0, 1], 4.0 - math.sqrt(1.0 - (1.0 - eps) ** 2)),
        (1.0 + eps, [0, 2], 6.0),
    ):
        pos = np.array([[2.0, 5.0], [6.0, 5.0 + h], [9.0, 5.0]])
        vel = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
        out = reference_run(pos, vel, L, 1)
        assert out["pairs"][0].tolist() == first_pair
        assert out["times"][0] == pytest.approx(first_t, rel=1e-12)


def _brute_force_two_disk_time(r0, v, L, n_img=40):
    a = np.arange(-n_img, n_img + 1, dtype=np.float64)
    img = np.stack(np.meshgrid(a, a, indexing="ij"), axis=-1).reshape(-1, 2) * L
    t = pair_collision_time(r0[None, :] + img, v[None, :])
    tmin = float(np.min(t))
    # images beyond the block need t >= ((n_img + 0.5) L - 1) / max|v_k|
    assert tmin < ((n_img + 0.5) * L - 1.0) / np.max(np.abs(v))
    return tmin


def test_long_flights_match_brute_force_image_search():
    # Two disks with random directions in a small box: the first collision often
    # needs several no-collision tau_cap steps and a far-away initial image.
    rng = np.random.default_rng(1)
    L = 3.0
    n_checked = 0
    n_long = 0  # flights longer than one tau_cap (need no-collision steps)
    for _ in range(40):
        pos = rng.uniform(0, L, size=(2, 2))
        r0 = pos[1] - pos[0]
        r0 -= L * np.round(r0 / L)
        if np.linalg.norm(r0) < 1.05:
            continue
        vel = rng.normal(size=(2, 2))
        t_bf = _brute_force_two_disk_time(r0, vel[1] - vel[0], L)
        out = reference_run(pos, vel, L, 1)
        assert out["times"][0] == pytest.approx(t_bf, rel=1e-9, abs=1e-12)
        assert out["contact_dist"][0] == pytest.approx(1.0, abs=1e-9)
        n_checked += 1
        v = vel[1] - vel[0]
        n_long += t_bf > (1.5 * L - 1.0) / np.max(np.abs(v))
    assert n_checked >= 20
    assert n_long >= 2


def _lattice_state(n, L, rng):
    side = int(math.ceil(math.sqrt(n)))
    a = L / side
    assert a > 1.0
    sites = np.array([(ix, iy) for ix in range(side) for iy in range(side)], dtype=np.float64)
    pos = (sites[:n] + 0.5) * a
    vel = rng.normal(size=(n, 2))
    vel -= vel.mean(axis=0)
    return pos, vel


@pytest.fixture(scope="module")
def many_collisions():
    rng = np.random.default_rng(0)
    L = 7.5
    pos, vel = _lattice_state(20, L, rng)
    out = reference_run(pos, vel, L, 2000)
    return pos, vel, L, out


def test_energy_and_momentum_conserved(many_collisions):
    pos, vel, L, out = many_collisions
    e0 = 0.5 * np.sum(vel**2)
    e1 = 0.5 * np.sum(out["vel"] ** 2)
    assert abs(e1 - e0) <= 1e-12 * e0
    p0 = vel.sum(axis=0)
    p1 = out["vel"].sum(axis=0)
    scale = np.sqrt(np.sum(vel**2))
    assert np.all(np.abs(p1 - p0) <= 1e-12 * scale)
    assert out["times"].shape == (2000,)
    assert out["pairs"].shape == (2000, 2)
    assert np.all(out["pairs"][:, 0] < out["pairs"][:, 1])
    assert np.all(np.diff(out["times"]) >= 0.0)
    assert out["virial"] > 0.0
    assert np.all((out["pos"] >= 0) & (out["pos"] < L))


def test_no_overlaps(many_collisions):
    _, _, _, out = many_collisions
    np.testing.assert_allclose(out["contact_dist"], 1.0, atol=1e-9)
    assert np.min(out["min_dist"]) >= 1.0 - 1e-9


def test_prefix_consistency(many_collisions):
    # a shorter run is a prefix of the longer one (determinism)
    pos, vel, L, out = many_collisions
    short = reference_run(pos, vel, L, 50)
    np.testing.assert_array_equal(short["pairs"], out["pairs"][:50])
    np.testing.assert_array_equal(short["times"], out["times"][:50])


def test_bad_box_raises():
    with pytest.raises(ValueError):
        reference_run(np.zeros((2, 2)), np.zeros((2, 2)), 2.0, 1)
    with pytest.raises(ValueError):
        reference_run(np.zeros((2, 2)), np.zeros((2, 2)), 1.5, 1)
