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

Disks of their own sizes (``diameters``, (N,)): contact at (d_i + d_j)/2; RSA
places the largest first; the lattice takes the largest diameter as its
spacing and puts the disks on random sites, and where that is too dense a
checkerboard square lattice takes over: the larger half of the disks on one
colour, the smaller half on the other, so nearest neighbours are always one of
each (a binary 1 : 1.4 mixture reaches nu = 0.78 so, against 0.64 on the
triangular lattice).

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
    "channel_positions",
    "initial_positions",
    "hunt_velocities",
    "validate_positions",
    "closest_pair",
]

RSA_MAX_SOLID_FRACTION = 0.3
#: Largest N placed by random sequential addition (above: the jittered lattice).
RSA_MAX_DISKS = 4096


def closest_pair(positions, box_length, diameters=None):
    """(distance, i, j) of the closest pair nearer than 1.5 d through the periodic
    box, (inf, -1, -1) if there is none: O(N) time and memory
    (:func:`jaxdem.space.neighbour_pairs_np`).  With ``diameters`` the distance
    is in units of each pair's contact distance (d_i + d_j)/2 (1: touching)."""
    reach = 1.0 if diameters is None else float(np.max(diameters))
    i, j, d = neighbour_pairs_np(positions, box_length, 1.5 * reach)
    if i.size == 0:
        return math.inf, -1, -1
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    if diameters is not None:
        diameters = np.asarray(diameters, np.float64)
        dist = dist / (0.5 * (diameters[i] + diameters[j]))
    k = int(np.argmin(dist))
    return float(dist[k]), int(i[k]), int(j[k])


def validate_positions(positions, box_length, tolerance=0.0, diameters=None, walls=False,
                       bumps=None, floor=0.0):
    """Check a user's positions: shape (N, 2), finite, inside [0, L), no overlap.

    ``tolerance``: the overlap (in d) accepted, as the engine does (pass the
    scene's ``tolerance``: disks touching to round-off are not an overlap);
    ``diameters``: (N,) for disks of their own sizes; ``walls``: a channel,
    whose centres must also keep their radius from y = 0 and y = L (the
    periodic check of the pairs is then conservative: it also tests pairs
    across the walls, which are at least a diameter apart there); ``bumps``
    (spacing, radius): a bumpy wall's fixed disks, which no disk may overlap;
    ``floor``: the bottom wall's height at the start (a vibrating floor's A).
    Returns the positions as float64.  Raises ValueError naming ``positions``.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise ValueError(f"positions must have shape (n_disks, 2), got {positions.shape}")
    if not np.all(np.isfinite(positions)):
        raise ValueError("positions must be finite")
    if np.any(positions < 0.0) or np.any(positions >= box_length):
        raise ValueError(f"positions must lie in [0, L) with L = {box_length:.6g}")
    if walls:
        radius = 0.5 if diameters is None else 0.5 * np.asarray(diameters, np.float64)
        gap = np.minimum(positions[:, 1] - radius - floor,
                         box_length - radius - positions[:, 1])
        if np.min(gap) < -tolerance:
            k = int(np.argmin(gap))
            raise ValueError(f"positions: disk {k} overlaps a wall (its centre is "
                             f"{-gap[k]:.6g} d past its contact height)")
        if bumps is not None:
            spacing, bump_radius = bumps
            dx = positions[:, 0] - spacing * np.round(positions[:, 0] / spacing)
            dx = np.minimum(np.abs(dx), spacing - np.abs(dx))
            dy = np.minimum(positions[:, 1], box_length - positions[:, 1])
            gap = np.hypot(dx, dy) - (radius + bump_radius)
            if np.min(gap) < -tolerance:
                k = int(np.argmin(gap))
                raise ValueError(f"positions: disk {k} overlaps a bump of the bumpy wall "
                                 f"({-gap[k]:.6g} d)")
    closest, i, j = closest_pair(positions, box_length, diameters)
    if closest < 1.0 - tolerance:
        unit = "d" if diameters is None else "contact distances"
        raise ValueError(
            f"positions overlap: disks {i} and {j} are {closest:.12g} {unit} apart (must be "
            f">= 1 within the overlap tolerance {tolerance:g})")
    return positions


def random_positions(n_disks, box_length, rng, max_trials_per_disk=20000, diameters=None,
                     strip=None):
    """Random sequential addition of ``n_disks`` disks (unit, or of ``diameters``,
    placed largest first) in the periodic box; ``strip`` (y_low, y_high): centres
    drawn with y in that range only (a channel's)."""
    positions = np.empty((n_disks, 2))
    order = np.arange(n_disks) if diameters is None else np.argsort(-diameters, kind="stable")
    radius = None if diameters is None else 0.5 * np.asarray(diameters, np.float64)[order]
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
        if strip is not None:
            candidates[:, 1] = strip[0] + candidates[:, 1] * ((strip[1] - strip[0]) / box_length)
        trials += batch
        for c in candidates:
            if placed:
                d = minimum_image_np(positions[:placed] - c, box_length)
                contact = 1.0 if radius is None else (radius[:placed] + radius[placed]) ** 2
                if np.any(np.einsum("ij,ij->i", d, d) < contact):
                    continue
            positions[placed] = c
            placed += 1
            if placed == n_disks:
                break
    out = np.empty_like(positions)
    out[order] = positions
    return out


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


def _checkerboard_positions(box_length, rng, diameters):
    """Disks of their own sizes on a square lattice of even side m (m^2 >= N): the
    larger half on the sites with i + j even, the smaller half on the others, at
    random; None if the spacing does not fit them."""
    n = len(diameters)
    m = int(math.ceil(math.sqrt(n)))
    m += m % 2
    a = box_length / m
    order = np.argsort(-np.asarray(diameters), kind="stable")
    large, small = order[:n // 2 + n % 2], order[n // 2 + n % 2:]
    d_large = float(np.max(diameters[large]))
    d_small = float(np.max(diameters[small])) if len(small) else 0.0
    # neighbours: across a site edge (one of each), across a diagonal (one colour)
    slack = min(a - 0.5 * (d_large + d_small), math.sqrt(2.0) * a - d_large)
    if slack <= 0.0:
        return None
    iy, ix = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    sites = np.stack([(ix + 0.5) * a, (iy + 0.5) * a], axis=-1).reshape(-1, 2)
    colour = ((ix + iy) % 2).reshape(-1)
    positions = np.empty((n, 2))
    positions[large] = sites[rng.choice(np.flatnonzero(colour == 0), len(large), replace=False)]
    positions[small] = sites[rng.choice(np.flatnonzero(colour == 1), len(small), replace=False)]
    jitter = 0.5 * slack * 0.999
    angle = rng.uniform(0.0, 2.0 * np.pi, n)
    radius = jitter * np.sqrt(rng.uniform(0.0, 1.0, n))
    positions = positions + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    return np.mod(positions, box_length)


def lattice_positions(n_disks, box_length, rng, diameters=None):
    """Jittered staggered (triangular-like) lattice with N of its sites occupied at
    random (spacing at least the largest of ``diameters``, 1 for unit disks); for
    disks of their own sizes the checkerboard lattice where that is too dense."""
    nearest, rows, cols = _lattice_shape(n_disks, box_length)
    reach = 1.0 if diameters is None else float(np.max(diameters))
    if nearest < reach and diameters is not None:
        positions = _checkerboard_positions(box_length, rng, np.asarray(diameters, np.float64))
        if positions is not None:
            return positions
    if nearest < reach:
        area = n_disks if diameters is None else float(np.sum(np.square(diameters)))
        nu = area * math.pi / (4.0 * box_length**2)
        raise ValueError(
            f"solid_fraction (nu) = {nu:.4g} cannot be reached with n_disks = {n_disks} "
            f"in a square periodic box (lattice spacing {nearest:.4g} d < {reach:g} d, the "
            f"largest diameter" + (", nor on a checkerboard)" if diameters is not None else ")"))
    ax, ay = box_length / cols, box_length / rows
    iy, ix = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    sites = np.stack([(ix + 0.5 * (iy % 2) + 0.25) * ax, (iy + 0.5) * ay], axis=-1).reshape(-1, 2)
    chosen = rng.choice(len(sites), size=n_disks, replace=False)
    positions = sites[chosen]
    # Each disk may move by half the slack without touching a neighbour.
    jitter = 0.5 * (nearest - reach) * 0.999
    angle = rng.uniform(0.0, 2.0 * np.pi, n_disks)
    radius = jitter * np.sqrt(rng.uniform(0.0, 1.0, n_disks))
    positions = positions + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    return np.mod(positions, box_length)


def channel_positions(n_disks, box_length, rng, diameters=None, clearance=0.0):
    """Disks between walls at y = 0 and y = L (periodic along x), every centre at
    least a = the largest radius + ``clearance`` (a bumpy wall's bump radius: then
    no disk starts on a bump; a vibrating floor's 2 A: then none starts below its
    highest point) from both walls' lines: random sequential addition
    for nu <= 0.3 and N <= RSA_MAX_DISKS, else a staggered lattice whose first
    and last rows sit at a and L - a, jittered within half its slack (and
    clipped into [a, L - a], which keeps each disk inside its own jitter disk)."""
    reach = 1.0 if diameters is None else float(np.max(diameters))
    a = 0.5 * reach + clearance
    area = n_disks if diameters is None else float(np.sum(np.square(diameters)))
    nu = area * math.pi / (4.0 * box_length**2)
    height = box_length - 2.0 * a                     # the centres' range in y
    if nu <= RSA_MAX_SOLID_FRACTION and n_disks <= RSA_MAX_DISKS:
        # RSA on the centres' strip, checked through the periodic box (conservative)
        return random_positions(n_disks, box_length, rng, diameters=diameters,
                                strip=(a, box_length - a))
    best = None
    for rows in range(2, 2 * int(math.ceil(math.sqrt(n_disks))) + 4):
        cols = int(math.ceil(n_disks / rows))
        ax, ay = box_length / cols, height / (rows - 1)
        nearest = min(ax, math.hypot(ax / 2.0, ay), 2.0 * ay)
        if best is None or nearest > best[0]:
            best = (nearest, rows, cols)
    nearest, rows, cols = best
    if nearest < reach:
        raise ValueError(
            f"solid_fraction (nu) = {nu:.4g} cannot be reached with n_disks = {n_disks} "
            f"in a channel between walls (lattice spacing {nearest:.4g} d < {reach:g} d)")
    ax, ay = box_length / cols, height / (rows - 1)
    iy, ix = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    sites = np.stack([(ix + 0.5 * (iy % 2) + 0.25) * ax, a + iy * ay], axis=-1).reshape(-1, 2)
    positions = sites[rng.choice(len(sites), size=n_disks, replace=False)]
    jitter = 0.5 * (nearest - reach) * 0.999
    angle = rng.uniform(0.0, 2.0 * np.pi, n_disks)
    radius = jitter * np.sqrt(rng.uniform(0.0, 1.0, n_disks))
    positions = positions + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], -1)
    positions[:, 1] = np.clip(positions[:, 1], a, box_length - a)
    positions[:, 0] = np.mod(positions[:, 0], box_length)
    return positions


def initial_positions(n_disks, box_length, rng, diameters=None, walls=False, clearance=0.0):
    """RSA for nu <= 0.3 and N <= RSA_MAX_DISKS (uniform, no lattice memory), the
    jittered lattice otherwise (``diameters``: (N,) for disks of their own sizes;
    ``walls``: a channel, :func:`channel_positions`, with ``clearance``)."""
    if walls:
        return channel_positions(n_disks, box_length, rng, diameters, clearance)
    area = n_disks if diameters is None else float(np.sum(np.square(diameters)))
    nu = area * math.pi / (4.0 * box_length**2)
    if nu <= RSA_MAX_SOLID_FRACTION and n_disks <= RSA_MAX_DISKS:
        positions = random_positions(n_disks, box_length, rng, diameters=diameters)
    else:
        positions = lattice_positions(n_disks, box_length, rng, diameters)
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
