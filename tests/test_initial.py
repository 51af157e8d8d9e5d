"""Initial states: Hunt's velocities, non-overlapping positions up to nu = 0.75."""

import math

import numpy as np
import pytest

import jaxdem as jd
from jaxdem import initial


@pytest.mark.parametrize("n", [2, 7, 50, 86])
def test_hunt_velocities_zero_momentum_unit_mean_speed(n):
    v = initial.hunt_velocities(n, np.random.default_rng(0))
    np.testing.assert_allclose(v.sum(axis=0), 0.0, atol=1e-14)
    assert np.mean(np.hypot(v[:, 0], v[:, 1])) == pytest.approx(1.0, rel=1e-14)
    speeds = np.hypot(v[:, 0], v[:, 1])
    assert np.sum(speeds == 0.0) == n % 2  # odd N: one disk at rest
    # the two halves are exact opposites: every velocity has its negative
    moving = v[speeds > 0]
    assert all(np.any(np.all(moving == -u, axis=1)) for u in moving)


@pytest.mark.parametrize("n,nu", [(50, 0.015), (64, 0.3), (70, 0.55), (86, 0.68),
                                  (86, 0.72), (256, 0.75), (10, 0.7)])
def test_positions_inside_box_and_non_overlapping(n, nu):
    scene = jd.Scene(n, nu)
    pos = initial.initial_positions(n, scene.box_length, np.random.default_rng(3))
    initial.validate_positions(pos, scene.box_length)  # raises on overlap or outside


def test_random_positions_are_uniform():
    L = 40.0
    pos = np.concatenate([initial.random_positions(40, L, np.random.default_rng(s)) for s in range(50)])
    hist, _ = np.histogram(pos[:, 0], bins=8, range=(0, L))
    expected = len(pos) / 8
    assert np.sum((hist - expected) ** 2 / expected) < 30  # chi^2, 7 dof, p ~ 1e-4


def test_validate_positions_errors():
    L = 5.0
    with pytest.raises(ValueError, match="overlap"):
        initial.validate_positions([[1.0, 1.0], [1.5, 1.0]], L)
    with pytest.raises(ValueError, match="overlap"):  # overlap through the periodic boundary
        initial.validate_positions([[0.2, 1.0], [4.9, 1.0]], L)
    with pytest.raises(ValueError, match=r"\[0, L\)"):
        initial.validate_positions([[1.0, 1.0], [5.0, 1.0]], L)
    with pytest.raises(ValueError, match="finite"):
        initial.validate_positions([[1.0, np.nan], [3.0, 1.0]], L)
    with pytest.raises(ValueError, match="shape"):
        initial.validate_positions([1.0, 2.0], L)
    # the wrong disk count is told with the shape the user gave, not the replicas' one
    with pytest.raises(ValueError, match=r"\(4, 2\) or \(3, 4, 2\), got \(5, 2\)$"):
        jd.initial_ensemble(jd.Scene(4, 0.1), 3, positions=np.ones((5, 2)))


def test_lattice_rejects_unreachable_density():
    with pytest.raises(ValueError, match="cannot be reached"):
        initial.lattice_positions(86, math.sqrt(86 * math.pi / (4 * 0.89)), np.random.default_rng(0))
