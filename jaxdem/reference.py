"""Independent, deliberately simple NumPy reference for hard-disk event-driven MD.

Contract: shares no code with :mod:`jaxdem.engine` (it is the oracle the
engine is tested against, and the baseline of ``jaxdem bench``).

Pure NumPy, float64, no jax.  Written for clarity, not speed: every step tests
every pair over a 3x3 block of periodic images.

Physics: N equal hard disks, diameter 1, mass 1, in a periodic square box of
side L > 2.  Between collisions disks move ballistically.  For a colliding pair
(i, j) with contact displacement r = x_j - x_i (the periodic image actually in
contact) and relative velocity v = v_j - v_i, b = r.v < 0, and normal
restitution e (1: elastic):

    dv = (1 + e)/2 (b / |r|^2) r,   v_i += dv,   v_j -= dv,

so the normal relative velocity b/|r| becomes -e b/|r|.  ``restitution_threshold``:
e = 1 when |b|/|r| is below it; ``contact_time`` (the TC model): e = 1 when
either disk collided less than that time ago.

Disks of their own sizes and masses (``diameters``, ``masses``): contact at
(d_i + d_j)/2.  Rough disks (``roughness`` beta > -1, or Walton's ``friction``
mu with ``beta0``; angular velocities ``spin``, moments I = q m (d/2)^2): the
oracle takes the velocities of the two contact points, v_i + a_i w_i t and
v_j - a_j w_j t (t = n rotated by +90 degrees), and solves the 2 x 2 linear
system K P = (1 + e) g_n n + (1 + beta) g_t t for the impulse P on i, with the
contact compliance K = (1/m_i + 1/m_j) 1 + (a_i^2/I_i + a_j^2/I_j) t t^T (how
an impulse at the contact changes the contact points' relative velocity); with
Walton's law the sticking impulse (beta0) is replaced by the sliding one,
P_n n + mu |P_n| sign(g_t) t, when its tangential part exceeds mu |P_n|.  It
then applies P and the torques a P_t to both disks.  (The engine instead uses
the closed-form impulse of jaxdem.law.Granular.)

Simple shear (Lees-Edwards): with ``shear_rate`` gamma the copy of the box one
cell up is displaced along x by the offset delta(t) = delta_0 + gamma L t and
moves faster by gamma L.  The oracle then tests, for each pair, the y images
b = -1, 0, 1 of j (at (x_j + b delta + a L, y_j + b L), moving with
v_j + b gamma L e_x) and, for each, the x images a = -1, 0, 1 around the
nearest; the collision uses that image's velocity, and a disk that leaves
through y = L (0) re-enters at y - L (+ L) with x -/+ delta and u_x -/+ gamma L.
Untested images are either two cells away in y (a gap >= L - 1, closed at
|v_y|) or 1.5 L away in x (closed at |v_x| + |gamma| L), so tau_cap becomes
0.99 min((L - 1) / max |v_y|, (1.5 L - 1) / (max |v_x| + |gamma| L)).

Walls (a channel): with ``walls`` the box is periodic along x only, between
flat walls at y = 0 and y = L that slide along x at -U/2 and +U/2
(``wall_speed`` U).  Pairs then test the x images a = -1, 0, 1 only (any
other is 1.5 L away along x: tau_cap = 0.99 (1.5 L - 1) / max |v_x|), and
every disk's wall contact, at y = a_i moving down or y = L - a_i moving up,
is an event of its own.  At contact the oracle takes the contact point
c = -a n from the centre (n the wall's normal into the gas), its velocity
relative to the wall g = v + omega z x c - (U_w, 0), and solves K P =
-(1 + e_w) g_n n - (1 + beta_w) g_t t (t = e_x, beta_w = -1: no tangential
term) with the compliance K = 1/m + (z x c)(z x c)^T / I, then applies P and
the torque (c x P)_z; e_w = 1 below ``restitution_threshold``, as for pairs.
With ``gravity`` g every disk falls, y += v_y t - g t^2 / 2 (relative motions,
hence pair contacts and tau_cap, are unchanged), and a wall contact is the
first positive real root of that quadratic (numpy.roots, polished by Newton
steps); with bumps, a falling disk's contact with a bump at rest in y is the
first real root of a quartic at which the two approach (eigenvalues of its
companion matrix, polished by Newton steps).
With ``vibration`` (A, omega, theta_0) the bottom wall is a floor at
y_w(t) = A (1 + sin(theta_0 + omega t)) moving at v_w = A omega cos(...): a
disk's contact with it is the first sign change of f(s) = y(s) - a - y_w(s)
from positive to non-positive on a grid of the coming flight (T/512 apart, T
the period, or finer when the next other event is close), refined by 200
bisections; the wall law then takes the velocity relative to the floor.

Bound on the image search (tau_cap)
-----------------------------------
Let r0 be the minimum image of x_j - x_i, so each component satisfies
|r0_k| <= L/2.  Any image r0 + L*(a, b) outside the 3x3 block has |a| >= 2 or
|b| >= 2, hence one component of magnitude >= 2L - L/2 = 1.5L.  Contact needs
|r + v t| = 1, in particular that component must shrink to <= 1 in magnitude,
which takes t >= (1.5L - 1) / |v_k| >= (1.5L - 1) / vmax, where vmax is the
largest |v_x| or |v_y| of any pair's relative velocity.  So every collision
occurring at t < (1.5L - 1) / vmax is with one of the 9 tested images.  We
use a safety factor 0.99 (covers rounding in the minimum image, which may make
|r0_k| exceed L/2 by a few ulps): tau_cap = 0.99 * (1.5L - 1) / vmax.  L > 2
makes this positive.  If the earliest found collision is later than tau_cap
we only advance by tau_cap (no collision) and search again.
"""

from __future__ import annotations

import numpy as np

_SAFETY = 0.99
_IMAGES = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)], dtype=np.float64)  # (9, 2)


def pair_collision_time(r, v, sigma=1.0):
    """Earliest t >= 0 with |r + v t| = sigma (default 1) while approaching, else inf.

    r, v: arrays of shape (..., 2) (relative displacement x_j - x_i and
    relative velocity v_j - v_i).  If already overlapping (|r| < 1) and
    approaching (r.v < 0), returns 0.0.  Returns float for 1-D input, an
    array of shape (...) otherwise.
    """
    r = np.asarray(r, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    b = np.sum(r * v, axis=-1)
    rr = np.sum(r * r, axis=-1)
    vv = np.sum(v * v, axis=-1)
    c = rr - np.asarray(sigma, dtype=np.float64) ** 2
    disc = b * b - vv * c
    hit = (b < 0.0) & (disc >= 0.0)
    # Stable root: t = c / (-b + sqrt(disc)); the denominator is > 0 when b < 0.
    denom = np.where(hit, -b + np.sqrt(np.where(hit, disc, 0.0)), 1.0)
    t = np.where(hit, c / denom, np.inf)
    t = np.where(hit & (t < 0.0), 0.0, t)  # overlapping and approaching -> 0
    if t.ndim == 0:
        return float(t)
    return t


def _wrap(x, L):
    x = np.mod(x, L)
    x[x >= L] -= L  # np.mod(-tiny, L) can round to exactly L
    return x


def _min_image(d, L):
    return d - L * np.round(d / L)


def _collision_impulse(r, vi, vj, wi, wj, ai, aj, mi, mj, Ii, Ij, e, beta, friction):
    """Impulse P on disk i (j receives -P) at contact r = x_j - x_i (see module doc)."""
    n = r / np.linalg.norm(r)
    t = np.array([-n[1], n[0]])
    g = (vj - aj * wj * t) - (vi + ai * wi * t)
    g_n, g_t = float(g @ n), float(g @ t)
    if not np.isfinite(Ii):          # smooth disks: no tangential coupling
        return (1.0 + e) * g_n / (1.0 / mi + 1.0 / mj) * n
    compliance = (1.0 / mi + 1.0 / mj) * np.eye(2) + (ai**2 / Ii + aj**2 / Ij) * np.outer(t, t)
    impulse = np.linalg.solve(compliance, (1.0 + e) * g_n * n + (1.0 + beta) * g_t * t)
    if friction is not None:
        p_n, p_t = float(impulse @ n), float(impulse @ t)
        if abs(p_t) > friction * abs(p_n):
            impulse = p_n * n + friction * abs(p_n) * np.sign(g_t) * t
    return impulse


def _falling_contact_times(r, u, reach, g):
    """(N, B) first contact times of disks falling at g relative to partners at rest
    in y: r(t) = r + u t + (0, g) t^2 / 2 (partner minus disk), |r(t)| = reach.  The
    quartic |r(t)|^2 - reach^2, multiplied out as polynomials in t, is solved by the
    eigenvalues of its companion matrix (numpy.linalg.eigvals, batched), the real
    roots are polished by Newton steps, and the first one at which the disks
    approach (the quartic's slope < 0) is the contact; inf where there is none."""
    x = [r[..., 0], u[..., 0]]                                   # x(t) coefficients
    y = [r[..., 1], u[..., 1], np.full(r.shape[:-1], 0.5 * g)]   # y(t) coefficients
    c = [np.zeros(r.shape[:-1]) for _ in range(5)]               # c[k] t^k
    for i, a in enumerate(x):
        for j, b in enumerate(x):
            c[i + j] = c[i + j] + a * b
    for i, a in enumerate(y):
        for j, b in enumerate(y):
            c[i + j] = c[i + j] + a * b
    c[0] = c[0] - reach**2
    lead = c[4][..., None]
    companion = np.zeros(r.shape[:-1] + (4, 4))
    companion[..., 1:, :3] = np.eye(3)
    companion[..., :, 3] = -np.stack(c[:4], axis=-1) / lead
    roots = np.linalg.eigvals(companion)                         # (..., 4) complex
    real = np.abs(roots.imag) <= 1e-6 * (1.0 + np.abs(roots.real))
    t = roots.real

    def f(t):
        return (((c[4][..., None] * t + c[3][..., None]) * t + c[2][..., None]) * t
                + c[1][..., None]) * t + c[0][..., None]

    def slope(t):
        return ((4 * c[4][..., None] * t + 3 * c[3][..., None]) * t
                + 2 * c[2][..., None]) * t + c[1][..., None]

    for _ in range(3):
        d = slope(t)
        t = np.where(real & (d != 0), t - f(t) / np.where(d != 0, d, 1.0), t)
    ok = real & (t > -1e-12) & (slope(t) < 0)
    return np.where(ok, np.maximum(t, 0.0), np.inf).min(axis=-1)


def _bump_times(pos, vel, radius, L, spacing, bump_radius, shifts=(0.0, 0.0),
                speeds=(0.0, 0.0), gravity=0.0):
    """Each disk's earliest contact with a bump (the disks at (j spacing + shift, 0)
    and (j spacing + shift, L), moving at the rows' ``speeds`` along x; the x
    images -1, 0, 1 around the nearest) and that bump's centre (in the cell).  Under
    ``gravity`` the disks fall and the bumps do not: the times are quartic roots
    (:func:`_falling_contact_times`)."""
    count = int(round(L / spacing))
    xs = np.arange(count) * spacing
    centres = np.concatenate([np.stack([xs + shifts[0], np.zeros(count)], -1),
                              np.stack([xs + shifts[1], np.full(count, L)], -1)])  # (2M, 2)
    velocity = np.concatenate([np.tile([speeds[0], 0.0], (count, 1)),
                               np.tile([speeds[1], 0.0], (count, 1))])           # (2M, 2)
    r = centres[None, :, :] - pos[:, None, :]                                # (N, 2M, 2)
    r[..., 0] = _min_image(r[..., 0], L)
    relative = velocity[None, :, :] - vel[:, None, :]
    best = np.full(len(pos), np.inf)
    where = np.zeros((len(pos), 2))
    for a in (-1.0, 0.0, 1.0):
        shifted = r + np.array([a * L, 0.0])
        if gravity:
            t = _falling_contact_times(shifted, relative, radius[:, None] + bump_radius,
                                       gravity)
        else:
            t = pair_collision_time(shifted, relative, radius[:, None] + bump_radius)
        k = np.argmin(t, axis=1)
        tk = t[np.arange(len(pos)), k]
        better = tk < best
        best = np.where(better, tk, best)
        where[better] = centres[k[better]]
    return best, where


def _falling_wall_times(y, vy, radius, L, g):
    """(time, kind) of each disk's next wall contact under gravity g > 0: the first
    positive root of y + v t - g t^2/2 = a (kind 0) or = L - a (kind 1)."""
    times, kinds = np.full(len(y), np.inf), np.zeros(len(y), np.int64)
    for i in range(len(y)):
        for kind, level in ((0, radius[i]), (1, L - radius[i])):
            roots = np.roots([-0.5 * g, vy[i], y[i] - level])
            roots = roots[np.isreal(roots)].real
            for _ in range(2):       # Newton polish of np.roots' eigenvalue roots
                roots = roots - (y[i] + vy[i] * roots - 0.5 * g * roots**2 - level) / (
                    vy[i] - g * roots)
            moving = vy[i] - g * roots           # the velocity at the root
            ok = roots[(roots > -1e-12) & ((moving < 0) if kind == 0 else (moving > 0))]
            if ok.size and ok.min() < times[i]:
                times[i], kinds[i] = max(float(ok.min()), 0.0), kind
    return times, kinds


def _vibrating_floor_times(y, vy, radius, g, vibration, t_abs, span):
    """Each disk's first contact with a vibrating floor within ``span`` from t_abs, or
    inf, by sampling (module doc); ``vibration`` (A, omega, theta_0)."""
    amplitude, omega, phase0 = vibration
    period = 2.0 * np.pi / omega
    span = min(span, 20.0 * period)
    step = min(period / 512.0, span / 64.0) if span > 0 else 0.0

    def f(s):
        floor = amplitude * (1.0 + np.sin(phase0 + omega * (t_abs + s)))
        return y[:, None] + vy[:, None] * s - 0.5 * g * s * s - radius[:, None] - floor

    times = np.full(len(y), np.inf)
    now = f(np.zeros((len(y), 1)))[:, 0]
    approach = vy - amplitude * omega * np.cos(phase0 + omega * t_abs)
    times[(now <= 0) & (approach < 0)] = 0.0
    if step <= 0:
        return times
    grid = np.arange(0.0, span + step, step)[None, :].repeat(len(y), axis=0)
    values = f(grid)
    falls = (values[:, :-1] > 0) & (values[:, 1:] <= 0)
    for i in np.nonzero(np.isinf(times) & falls.any(axis=1))[0]:
        k = int(np.argmax(falls[i]))
        lo, hi = grid[i, k], grid[i, k + 1]
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            gap = (y[i] + vy[i] * mid - 0.5 * g * mid * mid - radius[i]
                   - amplitude * (1.0 + np.sin(phase0 + omega * (t_abs + mid))))
            lo, hi = (mid, hi) if gap > 0 else (lo, mid)
        times[i] = hi
    return times


def _sheared_wrap(pos, vel, L, offset, gamma):
    """Lees-Edwards wrap: through y = L re-enter at y - L, x - offset, u_x - gamma L."""
    for _ in range(4):                      # a disk a few cells out comes back in steps
        up, down = pos[:, 1] >= L, pos[:, 1] < 0.0
        pos[up, 1] -= L
        pos[up, 0] -= offset
        vel[up, 0] -= gamma * L
        pos[down, 1] += L
        pos[down, 0] += offset
        vel[down, 0] += gamma * L
    pos[:, 0] = _wrap(pos[:, 0], L)
    return pos, vel


def _sheared_images(pos, vel, ii, jj, L, offset, gamma):
    """(P, 9, 2) displacements and velocities of the tested sheared images."""
    d = pos[jj] - pos[ii]
    v = vel[jj] - vel[ii]
    r_all, v_all = [], []
    for b in (-1.0, 0.0, 1.0):
        dx = d[:, 0] + b * offset
        dx = dx - L * np.round(dx / L)
        for a in (-1.0, 0.0, 1.0):
            r_all.append(np.stack([dx + a * L, d[:, 1] + b * L], axis=-1))
            v_all.append(np.stack([v[:, 0] + b * gamma * L, v[:, 1]], axis=-1))
    return np.stack(r_all, axis=1), np.stack(v_all, axis=1)


def reference_run(pos, vel, box_length, n_collisions, max_steps=10_000_000, restitution=1.0,
                  restitution_threshold=None, contact_time=None, last_collision=None,
                  diameters=None, masses=None, roughness=-1.0, friction=None, beta0=None,
                  inertia=0.5, spin=None, shear_rate=0.0, image_offset=0.0, walls=False,
                  wall_restitution=1.0, wall_roughness=-1.0, wall_speed=0.0, gravity=0.0,
                  bumps=None, bump_shift=(0.0, 0.0), vibration=None):
    """Run exactly `n_collisions` collisions.

    ``last_collision`` (N,): for the TC model, the time before the start at which
    each disk last collided (inf: never); returned updated as 'last_collision'.
    ``diameters``, ``masses`` (N,): disks of their own sizes (default 1 and 1);
    ``roughness`` (beta), or ``friction`` (mu) with ``beta0`` (Walton), with
    ``inertia`` q and angular velocities ``spin`` (N,): rough disks, returned
    as 'spin'.  ``shear_rate`` gamma (velocity units per d) and ``image_offset``
    delta_0: Lees-Edwards shear (module doc); the offset is returned as
    'image_offset' (mod L).  ``walls``: a channel (module doc) with the walls'
    restitution, roughness and relative speed; its wall contacts (they do not
    count as collisions) come back as 'wall_times', 'wall_disks', 'wall_kinds'
    (0 bottom, 1 top) and 'wall_impulses' (the momentum each disk gained), up
    to the last collision; ``gravity`` g along -y (needs walls); ``bumps``
    (spacing, radius): bumpy walls, disks centred at (j spacing, 0) and
    (j spacing, L) (kinds 2 and 3), with the flat walls behind them, fixed, or
    sliding with their walls at -/+ U/2 when ``wall_speed`` U is given, the rows
    shifted by ``bump_shift`` (bottom, top) at the start (returned as
    'bump_shift', mod the spacing).  ``vibration`` (A, omega, theta_0): the bottom
    wall is a vibrating floor (module doc), its phase theta_0 at the start
    (returned as 'wall_phase', mod 2 pi, at the end).

    Returns dict:
      'times'  (n_collisions,) absolute collision times (Python-float sum of steps)
      'pairs'  (n_collisions, 2) int, each row sorted i < j
      'pos'    (N, 2) positions wrapped into [0, L) at the last collision time
      'vel'    (N, 2) velocities after the last collision
      'virial' float, sum over collisions of r . (impulse on j) ((1 + e)/2 |b| for
               equal unit disks)
    Diagnostics (extra keys):
      'contact_dist' (n_collisions,) minimum-image distance of the colliding
                     pair, computed from the advanced wrapped positions
      'min_dist'     (n_collisions,) smallest minimum-image pair distance over
                     all pairs at each collision time (before the update)
    """
    L = float(box_length)
    pos = np.array(pos, dtype=np.float64).reshape(-1, 2)
    vel = np.array(vel, dtype=np.float64).reshape(-1, 2)
    if pos.shape != vel.shape:
        raise ValueError("pos and vel must have the same shape (N, 2)")
    n = pos.shape[0]
    diam = np.ones(n) if diameters is None else np.array(diameters, dtype=np.float64)
    mass = np.ones(n) if masses is None else np.array(masses, dtype=np.float64)
    d_max = float(np.max(diam))
    if not L > 2.0 * d_max:
        raise ValueError(f"box_length must be > 2 x the largest diameter, got {box_length}")
    rough = roughness > -1.0 or friction is not None
    moment = inertia * mass * (0.5 * diam) ** 2 if rough else np.full(n, np.inf)
    beta = beta0 if friction is not None else roughness
    omega = np.zeros(n) if spin is None else np.array(spin, dtype=np.float64)
    n_collisions = int(n_collisions)
    if n_collisions < 0:
        raise ValueError("n_collisions must be >= 0")
    gamma, offset = float(shear_rate), float(image_offset)
    sheared = gamma != 0.0 or offset != 0.0
    wall_times, wall_disks, wall_kinds, wall_impulses = [], [], [], []
    if walls and sheared:
        raise ValueError("walls and shear do not combine")
    if sheared:
        pos, vel = _sheared_wrap(pos, vel, L, offset, gamma)
    else:
        pos = _wrap(pos, L)

    ii, jj = np.triu_indices(n, k=1)  # all pairs i < j
    sigma = 0.5 * (diam[ii] + diam[jj])  # contact distance of each pair
    # time since each disk's last collision (for the TC model)
    age = (np.full(n, np.inf) if last_collision is None
           else np.array(last_collision, dtype=np.float64).reshape(n))
    times = np.zeros(n_collisions)
    pairs = np.zeros((n_collisions, 2), dtype=np.int64)
    contact_dist = np.zeros(n_collisions)
    min_dist = np.zeros(n_collisions)
    virial = 0.0
    t_abs = 0.0

    if n_collisions > 0 and ii.size == 0:
        raise ValueError("need at least two disks to collide")

    bump_speeds = (0.0, 0.0)
    if bumps is not None and wall_speed:
        bump_speeds = (-0.5 * wall_speed, 0.5 * wall_speed)
    bump_shift = [float(bump_shift[0]), float(bump_shift[1])]

    def advance(pos, vel, dt):
        if walls:
            if bumps is not None:
                for side in (0, 1):
                    bump_shift[side] += bump_speeds[side] * dt
            pos = pos + vel * dt
            if gravity:
                pos[:, 1] -= 0.5 * gravity * dt * dt
                vel = vel.copy()
                vel[:, 1] -= gravity * dt
            pos[:, 0] = _wrap(pos[:, 0], L)
            return pos, vel, offset
        if not sheared:
            return _wrap(pos + vel * dt, L), vel, offset
        moved = offset + gamma * L * dt
        pos, vel = _sheared_wrap(pos + vel * dt, vel, L, moved, gamma)
        return pos, vel, moved - L * np.floor(moved / L)

    k = 0
    steps = 0
    while k < n_collisions:
        steps += 1
        if steps > max_steps:
            raise RuntimeError("max_steps exceeded without reaching n_collisions")
        vrel = vel[jj] - vel[ii]  # (P, 2)
        if walls:
            vx_max = float(np.max(np.abs(vrel[:, 0])))
            with np.errstate(divide="ignore"):
                tau_cap = _SAFETY * (1.5 * L - d_max) / vx_max
            dx = _min_image(pos[jj, 0] - pos[ii, 0], L)
            r_img = np.stack([np.stack([dx + a * L, pos[jj, 1] - pos[ii, 1]], axis=-1)
                              for a in (-1.0, 0.0, 1.0)], axis=1)       # (P, 3, 2)
            v_img = np.broadcast_to(vrel[:, None, :], r_img.shape)
        elif sheared:
            r_img, v_img = _sheared_images(pos, vel, ii, jj, L, offset, gamma)
            vy_max = float(np.max(np.abs(vrel[:, 1])))
            vx_max = float(np.max(np.abs(vrel[:, 0]))) + abs(gamma) * L
            if vx_max == 0.0 and vy_max == 0.0:
                raise RuntimeError("all relative velocities are zero: no collision can occur")
            with np.errstate(divide="ignore"):
                tau_cap = _SAFETY * min((L - d_max) / vy_max, (1.5 * L - d_max) / vx_max)
        else:
            vmax = float(np.max(np.abs(vrel)))
            if vmax == 0.0:
                raise RuntimeError("all relative velocities are zero: no collision can occur")
            tau_cap = _SAFETY * (1.5 * L - d_max) / vmax
            r0 = _min_image(pos[jj] - pos[ii], L)  # (P, 2)
            r_img = r0[:, None, :] + L * _IMAGES[None, :, :]  # (P, 9, 2)
            v_img = np.broadcast_to(vrel[:, None, :], r_img.shape)
        t_img = pair_collision_time(r_img, v_img, sigma[:, None])  # (P, 9)
        flat = int(np.argmin(t_img))
        p, m = divmod(flat, t_img.shape[1])
        t_min = float(t_img[p, m])
        if walls:
            radius = 0.5 * diam
            if vibration is not None:
                # the fixed top wall as usual (its time from the flat-wall formulas, the
                # bottom one's dropped), the floor by sampling up to the next other event
                if gravity:
                    t_top, top = _falling_wall_times(pos[:, 1], vel[:, 1], radius, L, gravity)
                    t_top = np.where(top == 1, t_top, np.inf)
                else:
                    with np.errstate(divide="ignore", invalid="ignore"):
                        t_top = np.where(vel[:, 1] > 0, (L - radius - pos[:, 1]) / vel[:, 1],
                                         np.inf)
                span = min(t_min, tau_cap, float(np.min(t_top)))
                t_floor = _vibrating_floor_times(pos[:, 1], vel[:, 1], radius, gravity,
                                                 vibration, t_abs, span)
                t_wall = np.minimum(t_top, t_floor)
                kinds = np.where(t_floor < t_top, 0, 1)
            elif gravity:
                t_wall, kinds = _falling_wall_times(pos[:, 1], vel[:, 1], radius, L, gravity)
            else:
                with np.errstate(divide="ignore", invalid="ignore"):
                    t_wall = np.where(vel[:, 1] < 0, (pos[:, 1] - radius) / -vel[:, 1],
                                      np.where(vel[:, 1] > 0,
                                               (L - radius - pos[:, 1]) / vel[:, 1], np.inf))
                kinds = np.where(vel[:, 1] < 0, 0, 1)
            t_wall = np.maximum(t_wall, 0.0)
            bump_at = None
            if bumps is not None:
                t_bump, bump_at = _bump_times(pos, vel, radius, L, *bumps, shifts=bump_shift,
                                              speeds=bump_speeds, gravity=gravity)
                vx_top = float(np.max(np.abs(vel[:, 0])))
                with np.errstate(divide="ignore"):
                    tau_cap = min(tau_cap, _SAFETY * (1.5 * L - np.max(radius) - bumps[1])
                                  / vx_top)
                closer = t_bump < t_wall
                t_wall = np.where(closer, t_bump, t_wall)
                kinds = np.where(closer, np.where(bump_at[:, 1] > 0.5 * L, 3, 2), kinds)
            w = int(np.argmin(t_wall))
            if t_wall[w] < min(t_min, tau_cap):
                dt = float(t_wall[w])
                pos, vel, _ = advance(pos, vel, dt)
                t_abs += dt
                age += dt
                kind = int(kinds[w])
                if kind >= 2:             # a bump: the normal from its centre (x image)
                    centre = bump_at[w] + np.array([bump_speeds[kind % 2] * dt, 0.0])
                    d = pos[w] - centre
                    d[0] = _min_image(d[0], L)
                    normal = d / np.linalg.norm(d)
                else:
                    normal = np.array([0.0, 1.0 if kind == 0 else -1.0])
                c = -radius[w] * normal                       # centre -> contact point
                zc = np.array([-c[1], c[0]])                  # z x c
                # the surface's velocity: the wall's, or a bump row's (at rest unless the
                # bumps slide: then they move with their wall)
                side = kind % 2
                wall_velocity = np.array([(-0.5 if side == 0 else 0.5) * wall_speed
                                          if kind < 2 or bump_speeds[side] else 0.0, 0.0])
                if vibration is not None and kind == 0:
                    amplitude, w_floor, phase0 = vibration
                    wall_velocity[1] = amplitude * w_floor * np.cos(phase0 + w_floor * t_abs)
                g = vel[w] + omega[w] * zc - wall_velocity
                e_w = wall_restitution
                if restitution_threshold is not None and abs(g @ normal) < restitution_threshold:
                    e_w = 1.0
                target = -(1.0 + e_w) * (g @ normal) * normal
                if wall_roughness > -1.0:
                    tangent = np.array([-normal[1], normal[0]])
                    target = target - (1.0 + wall_roughness) * (g @ tangent) * tangent
                compliance = np.eye(2) / mass[w]
                if rough:
                    compliance = compliance + np.outer(zc, zc) / moment[w]
                impulse = np.linalg.solve(compliance, target)
                vel[w] += impulse / mass[w]
                if rough:
                    omega[w] += (c[0] * impulse[1] - c[1] * impulse[0]) / moment[w]
                age[w] = 0.0
                wall_times.append(t_abs)
                wall_disks.append(w)
                wall_kinds.append(kind)
                wall_impulses.append(impulse.copy())
                continue
            if not (np.isfinite(t_min) or np.isfinite(tau_cap)):
                raise RuntimeError("no disk moves towards another or a wall: no event can occur")

        if t_min > tau_cap:
            pos, vel, offset = advance(pos, vel, tau_cap)
            t_abs += tau_cap
            age += tau_cap
            continue

        # Advance everyone to the collision.
        i, j = int(ii[p]), int(jj[p])
        # Contact displacement of the colliding image, propagated exactly (the
        # impulse depends on velocities only through the image's relative one,
        # v_img, which the wraps of the advance leave unchanged)
        r = r_img[p, m] + v_img[p, m] * t_min
        pos, vel, offset = advance(pos, vel, t_min)
        t_abs += t_min
        age += t_min
        b = float(r @ v_img[p, m])
        rr = float(r @ r)
        e = restitution
        if restitution_threshold is not None and abs(b) / np.sqrt(rr) < restitution_threshold:
            e = 1.0
        if contact_time is not None and min(age[i], age[j]) < contact_time:
            e = 1.0
        vj = vel[i] + v_img[p, m] if sheared else vel[j]
        impulse = _collision_impulse(r, vel[i], vj, omega[i], omega[j],
                                     0.5 * diam[i],
                                     0.5 * diam[j], mass[i], mass[j], moment[i], moment[j],
                                     e, beta, friction)
        vel[i] += impulse / mass[i]
        vel[j] -= impulse / mass[j]
        if rough:
            torque = float(np.array([-r[1], r[0]]) @ impulse) / np.sqrt(rr)   # P_t
            omega[i] += 0.5 * diam[i] * torque / moment[i]
            omega[j] += 0.5 * diam[j] * torque / moment[j]
        age[i] = age[j] = 0.0

        times[k] = t_abs
        pairs[k] = (i, j)
        if walls:
            d = pos[jj] - pos[ii]
            d[:, 0] = _min_image(d[:, 0], L)
            d_all = np.linalg.norm(d, axis=1)
        elif sheared:
            d_img, _ = _sheared_images(pos, vel, ii, jj, L, offset, gamma)
            d_all = np.min(np.linalg.norm(d_img, axis=-1), axis=1)
        else:
            d_all = np.linalg.norm(_min_image(pos[jj] - pos[ii], L), axis=1)
        contact_dist[k] = d_all[p]
        min_dist[k] = float(np.min(d_all))
        virial += -float(r @ impulse)
        k += 1

    return {
        "times": times,
        "pairs": pairs,
        "pos": pos,
        "vel": vel,
        "virial": virial,
        "contact_dist": contact_dist,
        "min_dist": min_dist,
        "last_collision": age,
        "spin": omega,
        "image_offset": offset,
        "wall_times": np.asarray(wall_times),
        "wall_disks": np.asarray(wall_disks, np.int64),
        "wall_kinds": np.asarray(wall_kinds, np.int64),
        "wall_impulses": np.asarray(wall_impulses).reshape(-1, 2),
        "bump_shift": (np.mod(bump_shift, bumps[0]) if bumps is not None
                       else np.zeros(2)),
        "wall_phase": (float(np.mod(vibration[2] + vibration[1] * t_abs, 2.0 * np.pi))
                       if vibration is not None else 0.0),
    }
