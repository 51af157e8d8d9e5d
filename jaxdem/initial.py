"""Initial states: non-overlapping positions and Hunt's (1997) velocities.

Contract: host-side NumPy, float64, deterministic for a given
``numpy.random.Generator``.  Returns arrays; casting to the scene dtype and
moving to the device is the engine's job.  Everything here runs before any
compilation, and every failure raises :class:`ValueError` naming the parameter.

Positions:
  * ``random_positions``: random sequential addition (uniform trial points,
    rejected on overlap).  Fast and exactly uniform-and-non-overlapping up to
    nu ~ 0.4; it gives up (ValueError) if the trial budget runs out.
  * ``lattice_positions``: a triangular lattice squeezed to fit the square box
    (even number of rows so the stagger is periodic), N sites chosen at random
    among the lattice sites, each jittered within its free space.  Reaches the
    densest states the scene allows (nu = 0.75 > 0.72); the structure is
    then melted by the equilibration run (``equilibrate`` collisions per disk).
  * ``initial_positions`` picks RSA at nu <= 0.3 for N <= RSA_MAX_DISKS and the
    lattice otherwise (RSA here checks each trial point against every placed
    disk, O(N^2) in all; the lattice is O(N) and is melted the same way).

Checks (``validate_positions``, ``closest_pair``) use a cell grid: O(N) time
and memory, so a file of 10^6 positions is checked in seconds.

Velocities (Hunt 1997, "Discrete element simulations"): half of the disks get
u_x, u_y uniform in [-0.5, 0.5], the other half the same values with opposite
sign, so the total momentum is exactly zero; all are divided by the mean speed
u_m = sum |u| / N, so the mean speed is 1.  For odd N the pairs cover N - 1
disks and the last disk starts at rest (momentum stays exactly zero; its first
collision sets it moving).
"""

from __future__ import annotations

import math

import numpy as np

from .space import minimum_image_np, neighbour_pairs_np

__all__ = [
    "random_positions",
    "lattice_positions",
    "initial_positions",
    "hunt_velocities",
    "validate_positions",
    "closest_pair",
]

RSA_MAX_SOLID_FRACTION = 0.3
#: Largest N placed by random sequential addition (above: the jittered lattice).
RSA_MAX_DISKS = 4096


def closest_pair(positions, box_length):
    """(distance, i, j) of the closest pair nearer than 1.5 d through the periodic
    box, (inf, -1, -1) if there is none: O(N) time and memory
    (:func:`jaxdem.space.neighbour_pairs_np`)."""
    i, j, d = neighbour_pairs_np(positions, box_length, 1.5)
    if i.size == 0:
        return math.inf, -1, -1
    k = int(np.argmin(np.einsum("ij,ij->i", d, d)))
    return float(np.hypot(*d[k])), int(i[k]), int(j[k])


def validate_positions(positions, box_length, tolerance=0.0):
    """Check a user's positions: shape (N, 2), finite, inside [0, L), no overlap.

    ``tolerance``: the overlap (in d) accepted, as the engine does (pass the
    scene's ``tolerance``: disks touching to round-off are not an overlap).
    Returns the positions as float64.  Raises ValueError naming ``positions``.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions must have shape (n_disks, 2), got {positions.shape}")
    if not np.all(np.isfinite(positions)):
        raise ValueError("positions must be finite")
    if np.any(positions < 0.0) or np.any(positions >= box_length):
        raise ValueError(f"positions must lie in [0, L) with L = {box_length:.6g}")
    closest, i, j = closest_pair(positions, box_length)
    if closest < 1.0 - tolerance:
        raise ValueError(
            f"positions overlap: disks {i} and {j} are {closest:.12g} d apart (must be >= 1 "
            f"within the overlap tolerance {tolerance:g})")
    return positions


def random_positions(n_disks, box_length, rng, max_trials_per_disk=20000):
    """Random sequential addition of ``n_disks`` unit disks in the periodic box."""
    positions = np.empty((n_disks, 2))
    placed = 0
    trials = 0
    budget = max_trials_per_disk * n_disks
    batch = 64
    while placed < n_disks:
        if trials > budget:
            raise ValueError(
                "solid_fraction (nu) too high for random sequential addition "
                f"(placed {placed} of {n_disks}); use the lattice initializer")
        candidates = rng.uniform(0.0, box_length, size=(batch, 2))
        trials += batch
        for c in candidates:
            if placed:
                d = minimum_image_np(positions[:placed] - c, box_length)
                if np.min(np.einsum("ij,ij->i", d, d)) < 1.0:
                    continue
            positions[placed] = c
            placed += 1
            if placed == n_disks:
                break
    return positions


def _lattice_shape(n_disks, box_length):
    """Rows (even) and columns of the staggered lattice with the largest nearest-neighbour gap."""
    best = None
    for rows in range(2, 2 * int(math.ceil(math.sqrt(n_disks))) + 4, 2):
        cols = int(math.ceil(n_disks / rows))
        ax, ay = box_length / cols, box_length / rows
        # Neighbours: along a row (ax), diagonally to the staggered row, and two rows apart.
        nearest = min(ax, math.hypot(ax / 2.0, ay), 2.0 * ay)
        if best is None or nearest > best[0]:
            best = (nearest, rows, cols)
    return best


def lattice_positions(n_disks, box_length, rng):
    """Jittered staggered (triangular-like) lattice with N of its sites occupied at random."""
    nearest, rows, cols = _lattice_shape(n_disks, box_length)
    if nearest < 1.0:
        nu = n_disks * math.pi / (4.0 * box_length**2)
        raise ValueError(
            f"solid_fraction (nu) = {nu:.4g} cannot be reached with n_disks = {n_disks} "
            f"in a square periodic box (lattice spacing {nearest:.4g} d < 1)")
    ax, ay = box_length / cols, box_length / rows
    iy, ix = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    sites = np.stack([(ix + 0.5 * (iy % 2) + 0.25) * ax, (iy + 0.5) * ay], axis=-1).reshape(-1, 2)
    chosen = rng.choice(len(sites), size=n_disks, replace=False)
    positions = sites[chosen]
    # Each disk may move by half the slack without touching a neighbour.
    jitter = 0.5 * (nearest - 1.0) * 0.999
    angle = rng.uniform(0.0, 2.0 * np.pi, n_disks)
    radius = jitter * np.sqrt(rng.uniform(0.0, 1.0, n_disks))
    positions = positions + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    return np.mod(positions, box_length)


def initial_positions(n_disks, box_length, rng):
    """RSA for nu <= 0.3 and N <= RSA_MAX_DISKS (uniform, no lattice memory), the
    jittered lattice otherwise."""
    nu = n_disks * math.pi / (4.0 * box_length**2)
    if nu <= RSA_MAX_SOLID_FRACTION and n_disks <= RSA_MAX_DISKS:
        positions = random_positions(n_disks, box_length, rng)
    else:
        positions = lattice_positions(n_disks, box_length, rng)
    return np.mod(positions, box_length)


def hunt_velocities(n_disks, rng):
    """Hunt's antisymmetric uniform velocities scaled to unit mean speed (see module doc)."""
    half = n_disks // 2
    first = rng.uniform(-0.5, 0.5, size=(half, 2))
    velocities = np.zeros((n_disks, 2))
    velocities[:half] = first
    velocities[half:2 * half] = -first
    # Pairs are interleaved at random so the rest disk (odd N) and the +/- halves are not
    # tied to index order (which the lattice site choice already randomises).
    velocities = velocities[rng.permutation(n_disks)]
    mean_speed = np.mean(np.hypot(velocities[:, 0], velocities[:, 1]))
    return velocities / mean_speed
