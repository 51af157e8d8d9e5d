"""Boundaries: where disks live and how their images are found (the periodic box first).

Contract
--------
A boundary is a small frozen object whose methods are elementwise functions of
arrays of any shape (a scalar, a row of N partners, an (N, R) block): the
one-replica loop and the batched (N, R) loop call the same methods, and the
boundary holds all of the geometry the event loop knows about.  Per-replica
numbers (the box length L) are *traced* and passed in as a :class:`Geometry`,
so changing them does not recompile; the boundary object itself is static and
decides what is compiled (like jax-md's ``space.periodic``, which returns the
displacement and shift functions the simulation then calls).

Methods every boundary provides (d = 1: lengths in disk diameters)

* ``minimum_image(g, dx, dy) -> (rx, ry)``: the displacement of the image of
  a partner that the pair prediction uses.
* ``wrap(g, x, y) -> (x, y, sx, sy)``: positions brought back into the cell
  and the image shifts (whole box lengths, as floats) that did it; unwrapped
  position = wrapped + L (sx, sy).
* ``pair_horizon(g, rx, ry, dvx, dvy) -> (num, den)``: a time num/den before
  which no image but the minimum one of the pair can touch (the per-pair
  ``tau_safe``; ``den = 0`` when the pair does not move).  Used by
  :func:`jaxdem.events.row_times`.
* ``row_horizon(g, speed_k, speed_max)``: one such time for a whole row, given
  disk k's |v|_inf and a bound on every disk's |v|_inf (never later than any
  pair's ``tau_safe``; :func:`jaxdem.events.entry_with_row_horizon`).
* ``disk_event_kinds``: the number of event kinds the boundary contributes to
  a disk's own entry besides pair contacts and horizons (0 for the periodic
  boxes, 2 for :class:`Channel`'s walls).  A boundary with walls returns their
  contact times from ``disk_event(g, y0, vy, clock, radius, tolerance) ->
  (time, kind)`` and their velocity changes from ``apply_disk_event(g, kind,
  vx, vy, spin, radius, inertia) -> WallKick``; the event loop encodes the
  kind in the entry's stamp (:mod:`jaxdem.events`) and never traces either
  method when the count is 0.
* ``conserves_energy`` (static): whether the boundary's own events keep the
  kinetic energy (decides, with the law's, whether the loop tracks it).
* ``image(g, dx, dy, dvx, dvy) -> (rx, ry, dvx, dvy)``: the minimum image and
  the relative velocity *of that image* (in a periodic box the velocity is the
  partner's own; in a sheared box an image one cell up moves faster by gamma L).
* ``at_clock(g, clock)``: the geometry at ``clock`` after the last clock reset
  (the identity for a box that does not move; a sheared box's image offset
  grows with time).
* ``shears`` (static): whether a crossing of the y boundary changes u_x
  (``crossing_velocity``), so the loop traces that only where it happens.

:class:`Periodic` is the square periodic box of side L > 2 of Hunt (1997);
:class:`LeesEdwards` the same box under simple shear; :class:`Channel` the
box periodic along x between two flat walls at y = 0 and y = L (their
contacts are disk events).
:func:`minimum_image_np` is the same minimum image for host-side NumPy code
(initial states, position checks).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["Geometry", "Periodic", "PERIODIC", "LeesEdwards", "LEES_EDWARDS", "Channel",
           "WallKick", "WALL_BOTTOM", "WALL_TOP", "BUMP_BOTTOM", "BUMP_TOP", "BUMP_HORIZON",
           "DISK_HORIZON", "fall_time", "rise_time", "falling_contact_time",
           "first_falling_root", "vibrating_floor_time",
           "wall_side", "boundary_for", "minimum_image_np",
           "neighbour_pairs_np", "streaming_velocity"]


class Geometry(NamedTuple):
    """Traced per-replica numbers of a boundary (any shape that broadcasts)."""

    box_length: jax.Array    # L in d
    inv_box: jax.Array       # 1 / L (multiplying is cheaper than dividing per pair)
    reach: object = 1.0      # the largest contact distance (the largest diameter; 1: unit disks)
    image_offset: object = 0.0   # Lees-Edwards: x offset of the images one cell up, in d
    shear_speed: object = 0.0    # Lees-Edwards: gamma L, their x velocity relative to the cell
    walls: object = None         # Channel: (7, *B) restitution, roughness, U/2, g, threshold,
    #                              bump spacing, bump radius
    bump_offset: object = None   # Channel with sliding bumps: (2, *B) the bottom and top
    #                              rows' x shift at the last clock reset
    wall_phase: object = None    # Channel with a vibrating floor: (*B) its phase theta in
    #                              [0, 2 pi) at the last clock reset (at_clock: at the clock)


@dataclasses.dataclass(frozen=True)
class Periodic:
    """Square periodic box of side L (Hunt 1997, Fig. 1); exact for L > 2 d.

    Minimum image: |r_c| <= L/2 per component.  Any other image of a partner lies
    at least L - D - sign(v_c) r_c >= L/2 - D away along some axis c (to contact
    distance D, the largest in the scene: 1 for unit disks, the largest
    diameter for sized ones) and cannot touch before that gap closes at speed
    |v_c|, which gives the horizons below; exact for L > 2 D.
    """

    name: str = "periodic"
    disk_event_kinds: int = 0
    shears: bool = False
    conserves_energy: bool = True   # the boundary itself never changes the kinetic energy
    gravity: bool = False           # no body force (a channel's may have one)

    @staticmethod
    def geometry(box_length, reach=1.0) -> Geometry:
        box_length = jnp.asarray(box_length)
        return Geometry(box_length, 1.0 / box_length, reach)

    @staticmethod
    def at_clock(g: Geometry, clock) -> Geometry:
        return g

    @staticmethod
    def minimum_image(g: Geometry, dx, dy):
        return (dx - g.box_length * jnp.round(dx * g.inv_box),
                dy - g.box_length * jnp.round(dy * g.inv_box))

    @classmethod
    def image(cls, g: Geometry, dx, dy, dvx, dvy):
        rx, ry = cls.minimum_image(g, dx, dy)
        return rx, ry, dvx, dvy

    @staticmethod
    def wrap(g: Geometry, x, y):
        sx, sy = jnp.floor(x * g.inv_box), jnp.floor(y * g.inv_box)
        return x - g.box_length * sx, y - g.box_length * sy, sx, sy

    @staticmethod
    def wrap_coordinate(g: Geometry, x):
        """One coordinate into [0, L) (no image count)."""
        return x - g.box_length * jnp.floor(x * g.inv_box)

    @staticmethod
    def pair_horizon(g: Geometry, rx, ry, dvx, dvy):
        """tau_safe = min_c (L - D - sign(v_c) r_c) / |v_c| as num / den (D = ``g.reach``,
        1 for unit disks: no pair's contact distance exceeds it).

        Both divisions merged into one (min(gx/ax, gy/ay) = min(gx ay, gy ax)/(ax ay))
        so a row keeps one division per pair (see :func:`jaxdem.events.row_times`).
        """
        ax, ay = jnp.abs(dvx), jnp.abs(dvy)
        gap = g.box_length - g.reach
        gx = gap - jnp.where(dvx >= 0, rx, -rx)
        gy = gap - jnp.where(dvy >= 0, ry, -ry)
        bx, by = ax > 0, ay > 0
        both = bx & by
        num = jnp.where(both, jnp.minimum(gx * ay, gy * ax),
                        jnp.where(bx, gx, jnp.where(by, gy, 1.0)))
        den = jnp.where(both, ax * ay, jnp.where(bx, ax, ay))
        return num, den

    @staticmethod
    def row_horizon(g: Geometry, speed_k, speed_max):
        """(L/2 - D) / (|v_k|_inf + max_j |v_j|_inf): no image but the minimum one of
        any pair (k, j) touches before it (inf when every disk is at rest).

        Any other image of j lies at least L/2 away from k along some axis and must
        close to D (the largest contact distance) along it at a speed
        <= |v_k|_inf + max_j |v_j|_inf, so this is never later than the per-pair
        :meth:`pair_horizon`."""
        return (0.5 * g.box_length - g.reach) / (speed_k + speed_max)


#: The periodic box (the boundary of every scene so far).
PERIODIC = Periodic()


@dataclasses.dataclass(frozen=True)
class LeesEdwards(Periodic):
    """The periodic box under simple shear u_x = gamma y (Lees & Edwards 1972).

    The cells above and below slide: the copy of the box one cell up (y + L)
    is displaced by the image offset delta(t) = delta_0 + gamma L t along x
    (taken mod L) and moves faster by gamma L.  The geometry carries delta at
    the last clock reset and gamma L (``image_offset``, ``shear_speed``, traced
    per replica); :meth:`at_clock` advances delta to a time after the reset.

    * Minimum image of x_j - x_k = (dx, dy): the y image n = round(dy / L)
      first, then along x the image of dx - n delta: r = (dx - n delta - L m,
      dy - n L), whose velocity relative to k is (dvx - n gamma L, dvy).
    * Horizons: any other image either has another y image (|dy'| >= L/2, the
      same y gap as in :class:`Periodic`, closed at |dvy|, which shear does
      not change) or the same y image and another x image (the x gap closed at
      the image's own |dvx - n gamma L|): :meth:`Periodic.pair_horizon` with
      the image's relative velocity (which :func:`jaxdem.events.pair_geometry`
      passes) is exact.  A row horizon would need a bound on n over a chunk;
      there is none, so sheared scenes use per-pair horizons.
    * Crossings: a disk that leaves through y = L re-enters at y - L with
      x - delta and u_x - gamma L (its peculiar velocity u_x - gamma (y - L/2)
      is continuous).  Positions only wrap at clock resets (a row finds the
      right image of a disk outside the cell just as well), so :meth:`wrap`
      applies the offset and :meth:`crossing_velocity` the velocity change there.
    * Unwrapped positions: x + L sx + sy delta, y + L sy (``wrap``'s counts).
    """

    name: str = "lees-edwards"
    shears: bool = True

    @staticmethod
    def geometry(box_length, reach=1.0, image_offset=0.0, shear_speed=0.0) -> Geometry:
        box_length = jnp.asarray(box_length)
        return Geometry(box_length, 1.0 / box_length, reach, image_offset, shear_speed)

    @staticmethod
    def at_clock(g: Geometry, clock) -> Geometry:
        return g._replace(image_offset=g.image_offset + g.shear_speed * clock)

    @classmethod
    def minimum_image(cls, g: Geometry, dx, dy):
        return cls.image(g, dx, dy, 0.0, 0.0)[:2]

    @staticmethod
    def image(g: Geometry, dx, dy, dvx, dvy):
        n = jnp.round(dy * g.inv_box)
        dx = dx - n * g.image_offset
        return (dx - g.box_length * jnp.round(dx * g.inv_box), dy - g.box_length * n,
                dvx - n * g.shear_speed, dvy)

    @staticmethod
    def wrap(g: Geometry, x, y):
        sy = jnp.floor(y * g.inv_box)
        x = x - sy * g.image_offset
        sx = jnp.floor(x * g.inv_box)
        return x - g.box_length * sx, y - g.box_length * sy, sx, sy

    @staticmethod
    def crossing_velocity(g: Geometry, vx, sy):
        """u_x after ``sy`` crossings of the top boundary (negative: bottom)."""
        return vx - sy * g.shear_speed

    @staticmethod
    def advance_offset(g: Geometry, clock):
        """delta at ``clock`` after the reset, mod L (in [0, L))."""
        offset = g.image_offset + g.shear_speed * clock
        return offset - g.box_length * jnp.floor(offset * g.inv_box)

    @staticmethod
    def row_horizon(g: Geometry, speed_k, speed_max):
        raise NotImplementedError("a sheared box uses per-pair horizons (LeesEdwards docstring)")


#: The sheared periodic box (its shear rate and offset are per replica, in the state).
LEES_EDWARDS = LeesEdwards()


#: Kinds of a channel's disk events (the event's ``kind``): the flat wall at y = 0 (or
#: the vibrating floor) and the one at y = L, a bump of the bottom and of the top wall,
#: and a horizon (a re-prediction only, no contact: a bump zone's edge or window, or the
#: end of a vibrating floor's search window; ``BUMP_HORIZON`` is its first name).
WALL_BOTTOM, WALL_TOP, BUMP_BOTTOM, BUMP_TOP, DISK_HORIZON = 0, 1, 2, 3, 4
BUMP_HORIZON = DISK_HORIZON


def wall_side(kind):
    """WALL_BOTTOM or WALL_TOP: the wall a contact of ``kind`` belongs to."""
    return jnp.where((kind == WALL_TOP) | (kind == BUMP_TOP), WALL_TOP, WALL_BOTTOM)


class WallKick(NamedTuple):
    """A wall contact's velocity changes, in float64 (per unit mass: the wall is
    infinitely heavy, so the disk's mass only enters its momentum and energy)."""

    dvx: jax.Array
    dvy: jax.Array
    dspin: jax.Array | None = None   # rough disks only


def _earlier_bump_event(best_t, best_k, contact, horizon, kind):
    """A row's bump event (its earliest contact of ``kind`` if before its horizon,
    else the horizon) folded into the earliest so far (None: none yet)."""
    is_contact = contact < horizon
    t_side = jnp.where(is_contact, contact, horizon)
    k_side = jnp.where(is_contact, kind, BUMP_HORIZON).astype(jnp.int32)
    if best_t is None:
        return t_side, k_side
    first = t_side < best_t
    return jnp.where(first, t_side, best_t), jnp.where(first, k_side, best_k)


def fall_time(height, v, accel):
    """Time for a body at ``height`` >= 0 above a level, moving up at ``v``, to fall to
    that level under the acceleration ``accel`` > 0 along -y: the positive root of
    height + v t - accel t^2 / 2 = 0, (v + s) / accel with s = sqrt(v^2 + 2 accel
    height), written 2 height / (s - v) where v < 0 (no cancellation either way)."""
    s = jnp.sqrt(v * v + 2.0 * accel * height)
    return jnp.where(v >= 0, (v + s) / accel,
                     2.0 * height / jnp.where(s - v > 0, s - v, 1.0))


def rise_time(depth, v, accel):
    """Time for a body ``depth`` >= 0 below a level, moving up at ``v``, to reach it
    under the acceleration ``accel`` > 0 along -y: only if v > 0 and v^2 >= 2 accel
    depth, first at the smaller root 2 depth / (v + sqrt(v^2 - 2 accel depth));
    else inf."""
    disc = v * v - 2.0 * accel * depth
    up = (v > 0) & (disc >= 0)
    root = v + jnp.sqrt(jnp.where(up, disc, 0.0))
    return jnp.where(up, 2.0 * depth / jnp.where(up, root, 1.0), jnp.inf)


#: Bisection steps for a root of :func:`first_falling_root`: 2^-64 of a bracket no
#: longer than a flight to the floor (at most ~1e3 in d/sqrt(psi) for g >= 1e-3), below
#: 1e-16.
BISECTION_STEPS = 64

#: Bisection steps for a stationary point of f (a root of f'): only the pieces' ends
#: depend on it, and f is flat there, so an end found within delta = 2^-32 of the
#: piece's length moves f by f'' delta^2 / 2 ~ 1e-19 f'' W^2, below f's round-off
#: (the root's own bisection then runs to 2^-64).  Half the steps of a root:
#: bumps under gravity ran 1.38x and a vibrating floor 1.60x faster than with 64
#: (measured side by side, README).
STATIONARY_STEPS = 32


def _bisect(fn, lo, hi, steps=BISECTION_STEPS):
    """(lo, hi) narrowed by halving ``steps`` times, keeping fn(lo) > 0 >= fn(hi)
    where the bracket held it (elementwise; a fixed count, so it vectorises).
    Unrolled, not a ``fori_loop``: the loop nested in the event loop's body came
    out wrong in the replica-sharded program (one stationary point's bisection
    returned its bracket's end; 1 event in ~1e6 under two CPU devices, measured,
    and right again once anything else changed the compiled program)."""
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        above = fn(mid) > 0
        lo, hi = jnp.where(above, mid, lo), jnp.where(above, hi, mid)
    return lo, hi


def falling_contact_time(px, py, ux, uy, accel, reach, limit):
    """First time t in (0, ``limit``] at which two disks that move relative to each
    other along a parabola touch, or inf: the relative position is
    r(t) = p + u t + (0, accel) t^2 / 2 (p the partner's centre minus the disk's,
    u their relative velocity, accel > 0 the partner's acceleration relative to the
    disk: a falling disk and a fixed bump), and contact is f(t) = |r(t)|^2 - R^2 = 0
    with R = ``reach``.  f is the quartic

        f = c0 + c1 t + c2 t^2 + c3 t^3 + c4 t^4,   c0 = |p|^2 - R^2,  c1 = 2 p.u,
        c2 = |u|^2 + accel p_y,  c3 = accel u_y,  c4 = accel^2 / 4,

    and its first root is isolated without solving it in closed form (Ferrari's
    formulas cancel badly near the grazing and resting contacts that gravity
    makes common): f'' = 2 c2 + 6 c3 t + 12 c4 t^2 vanishes at most twice, at
    t = (-u_y -+ sqrt(u_y^2 - 2 c2 / 3)) / accel, and :func:`first_falling_root`
    takes it from there.  A contact is a root at which f falls (the disks
    approach).  A disk already touching (f(0) <= 0) and approaching (f'(0) < 0)
    meets now (t = 0); one touching and leaving (a contact just resolved) is not
    found again, while a return along the parabola (a bounce on top of a bump)
    is."""
    c0 = px * px + py * py - reach * reach
    c1 = 2.0 * (px * ux + py * uy)
    c2 = ux * ux + uy * uy + accel * py
    c3 = accel * uy
    c4 = 0.25 * accel * accel

    def f(t):
        return (((c4 * t + c3) * t + c2) * t + c1) * t + c0

    def slope(t, c=(c1, c2, c3, c4)):
        return ((4.0 * c[3] * t + 3.0 * c[2]) * t + 2.0 * c[1]) * t + c[0]

    limit = jnp.maximum(limit, 0.0)
    disc = uy * uy - (2.0 / 3.0) * c2
    real = disc > 0
    root = jnp.sqrt(jnp.where(real, disc, 0.0))
    s1 = jnp.where(real, jnp.clip((-uy - root) / accel, 0.0, limit), limit)
    s2 = jnp.where(real, jnp.clip((-uy + root) / accel, 0.0, limit), limit)
    stacked = _stacked((c1, c2, c3, c4), limit)
    return first_falling_root(f, lambda t: slope(t, stacked), s1, s2, limit)


def _stacked(params, limit):
    """``params`` broadcast to ``limit``'s shape with a trailing axis of 1, for a
    ``slope_stacked`` of :func:`first_falling_root`."""
    return tuple(jnp.expand_dims(jnp.broadcast_to(q, jnp.shape(limit)), -1) for q in params)


def first_falling_root(f, slope_stacked, s1, s2, limit):
    """First time t in [0, ``limit``] at which a smooth f falls through zero, or inf,
    given f, its derivative ``slope_stacked`` (for times with a trailing axis of 3:
    the three pieces bisected at once) and the zeros 0 <= s1 <= s2 <= limit of f''
    (at most two in [0, limit]; a missing one given as ``limit``), elementwise.

    f' is monotone on each of [0, s1], [s1, s2], [s2, limit], so has at most one
    root there (a stationary point of f, found by bisecting f' where it changes
    sign, to 2^-32 of the piece: :data:`STATIONARY_STEPS`); the at most seven points 0 <= m1 <= s1 <= m2 <= s2 <= m3 <= limit then
    cut [0, limit] into pieces on each of which f is monotone, and a piece holds
    a root exactly when f changes sign over it.  The first root at which f falls
    lies in the first piece that starts falling (f' <= 0 at its left end) and
    ends at f <= 0; bisection keeps f(lo) > 0 >= f(hi) and returns hi, within
    2^-64 of the piece's length past the root.  f(0) <= 0 with f'(0) < 0 (falling
    now): 0.  f(0) <= 0 with f'(0) > 0 (a contact just resolved, f(0) a
    round-off either side of 0) starts on a rising piece, so that contact is not
    found again while a later return is.

    Every sign of f' that decides a piece comes from the one evaluation that cut
    the pieces (f' at the ends of [0, s1], [s1, s2], [s2, limit], and at a
    stationary point the side the bisection kept, which is at_right's by
    construction), never from a second evaluation of f' at the same time.  At a
    stationary point f' is zero up to round-off, and two evaluations of it need not
    round alike: XLA contracts multiply-adds into FMAs per program, so the same
    polynomial rounds differently in two fusions or two compiled programs.  A
    second evaluation read as rising made the piece after a maximum of f (a disk
    coming down onto a bump after rising from it) hold no contact, and the disk
    fell into the bump: replicas flagged OVERLAP in the replica-sharded program
    only (README, walls)."""
    # f' is monotone on each of [0, s1], [s1, s2], [s2, limit] (stacked on a last axis,
    # one bisection for the three): a stationary point inside where it changes sign
    left = jnp.stack([jnp.zeros_like(limit), s1, s2], axis=-1)
    right = jnp.stack([s1, s2, limit], axis=-1)
    at_left, at_right = slope_stacked(left), slope_stacked(right)
    sign = jnp.where(at_right > at_left, 1.0, -1.0)    # sign * f' is negative at left
    _, hi = _bisect(lambda t: -sign * slope_stacked(t), left, right, STATIONARY_STEPS)
    stationary = jnp.where(at_left * at_right < 0, hi, right)
    points = [jnp.zeros_like(limit)]
    for i, end in enumerate((s1, s2, limit)):
        points += [stationary[..., i], end]
    values = [f(t) for t in points]
    # f' at each sub-piece's left end: a piece's own left end, and past its
    # stationary point the sign of its right end (the bisection kept that side)
    slopes = []
    for i in range(3):
        slopes += [at_left[..., i], at_right[..., i]]
    found = jnp.zeros(jnp.shape(limit), bool)
    lo, hi = points[-1], points[-1]
    # walk the pieces backwards so that the first bracket wins; a piece that starts
    # rising (f' > 0 at its left end) rises throughout and holds no contact
    for k in range(len(points) - 1, 0, -1):
        bracket = (values[k] <= 0) & (slopes[k - 1] <= 0)
        lo = jnp.where(bracket, points[k - 1], lo)
        hi = jnp.where(bracket, points[k], hi)
        found = found | bracket
    _, hi = _bisect(f, lo, hi)
    time = jnp.where(found, hi, jnp.inf)
    return jnp.where((values[0] <= 0) & (slopes[0] < 0), 0.0, time)


#: 2 pi, the period of a vibrating floor's phase.
TWO_PI = 2.0 * math.pi


def vibrating_floor_time(height, v, accel, amplitude, omega, phase, limit):
    """First time t in [0, ``limit``] (``limit`` at most one period 2 pi / omega) at
    which a disk meets a floor oscillating as y_w = A (1 + sin(theta + omega t)),
    or inf: ``height`` = y - a is the disk's centre height minus its radius, v its
    v_y and ``accel`` >= 0 the gravity g, now; the floor's phase now is ``phase``.
    Contact is the first root at which

        f(t) = (height - A) + v t - g t^2 / 2 - A sin(theta + omega t)

    falls (the disk approaches the floor); no closed form exists.  f'' = -g +
    A omega^2 sin(theta + omega t) vanishes where sin = c = g / (A omega^2): at
    most twice in a period (phases arcsin c and pi - arcsin c; never where c >= 1,
    Gamma = A omega^2 / g <= 1, when f is concave), so :func:`first_falling_root`
    isolates the root.  A disk just bounced off the floor starts on a rising
    piece and is not found again; its return (the bouncing ball) is."""
    limit = jnp.maximum(limit, 0.0)
    level = height - amplitude

    def f(t, p=(level, v, accel, amplitude, omega, phase)):
        return (p[0] + (p[1] - 0.5 * p[2] * t) * t) - p[3] * jnp.sin(p[5] + p[4] * t)

    def slope(t, p=(v, accel, amplitude, omega, phase)):
        return (p[0] - p[1] * t) - p[2] * p[3] * jnp.cos(p[4] + p[3] * t)

    c = accel / (amplitude * omega * omega)
    real = c < 1.0
    first = jnp.arcsin(jnp.where(real, c, 0.0))
    z1 = jnp.mod(first - phase, TWO_PI) / omega
    z2 = jnp.mod((math.pi - first) - phase, TWO_PI) / omega
    s1 = jnp.where(real, jnp.clip(jnp.minimum(z1, z2), 0.0, limit), limit)
    s2 = jnp.where(real, jnp.clip(jnp.maximum(z1, z2), 0.0, limit), limit)
    stacked = _stacked((v, accel, amplitude, omega, phase), limit)
    return first_falling_root(f, lambda t: slope(t, stacked), s1, s2, limit)


@dataclasses.dataclass(frozen=True)
class Channel(Periodic):
    """A channel periodic along x (period L) between flat walls at y = 0 and y = L.

    Hunt's square cell with its y boundary replaced by two walls (the gap is
    the box side L, so nu = N pi d^2 / (4 L^2) is the solid fraction of the
    channel between the walls; centres move in [a, L - a], a = d/2 the radius).

    * Pairs: the minimum image along x only; no image along y exists, so the
      horizon of :meth:`Periodic.pair_horizon` keeps its x gap alone (a pair
      that does not move along x never meets another image: den = 0), and the
      row horizon (L/2 - D)/(|v_k| + V) stays valid (it bounds the x gap's
      closing time from below).
    * Wall contacts are *disk events* (``disk_event_kinds`` = 2, kinds
      :data:`WALL_BOTTOM`, :data:`WALL_TOP`): a centre at y moving at v_y < 0
      meets the bottom wall after (y - a) / (-v_y), one moving up the top wall
      after (L - a - y) / v_y (:meth:`disk_event`; straight flights, so no
      quadratic).  The event loop keeps each disk's entry at the minimum of its
      pair row and its wall time, and recomputes both whenever the disk's
      trajectory changes, so the engine's invariant (an entry bounds all of the
      disk's events) holds for wall contacts as well.
    * The wall law (:meth:`apply_disk_event`), with n the wall's normal into the
      gas, s = +1 at the bottom and -1 at the top, and the walls sliding along x
      at -/+ U/2 (``moving:U``; plane Couette flow; 0: at rest):
        normal: v_y' = -e_w v_y (restitution e_w in (0, 1]; 1 below the scene's
        ``restitution_threshold`` impact speed, as for pairs);
        tangential (only where the scene gives the walls a roughness beta_w > -1,
        ``tangential``): the contact point's velocity relative to the wall,
        g_t = v_x - U_w + s a omega (the omega term for rough disks), becomes
        -beta_w g_t.  The impulse per mass is dv_x = -(1 + beta_w) g_t K with
        K = 1 for disks that do not rotate and K = q/(1 + q) for rough disks of
        I = q m a^2, which also turn by d omega = s dv_x / (q a)
        (d g_t = dv_x + s a d omega = dv_x / K).  beta_w = -1: smooth walls
        (no tangential impulse); 0: the contact point leaves with the wall.
      Kinetic energy is kept where e_w = 1 and beta_w = +-1 at rest, and where
      e_w = 1 and beta_w = -1 when moving (``conserves_energy``, static: it
      decides whether the loop tracks the energy).
    * Positions wrap along x only (``wrap``'s sy is always 0).
    * Gravity (``gravity`` static, g traced in ``walls[3]``): every disk falls
      at g along -y, so relative motions stay straight (pairs, images and
      horizons are unchanged) and only a disk's own height is parabolic,
      y(t) = y0 + v0 t - g t^2 / 2, v_y(t) = v0 - g t with t since the last
      clock reset (:meth:`fall`; the loop keeps (y0, v0) as its x0 form and a
      collision's dv changes v0 as it would v).  The wall times are then the
      roots of a quadratic, taken in the form without cancellation
      (:meth:`disk_event`).
    * A vibrating floor (``vibrates`` static; ``walls="vibrated:A:F"``, A in
      ``walls[7]``, omega = 2 pi F in ``walls[8]``): the bottom wall is at
      y_w = A (1 + sin theta), theta = omega t (its lowest point the line y = 0,
      at mid-height moving up at t = 0), and moves at v_w = A omega cos theta;
      the phase at the last clock reset rides in ``Geometry.wall_phase``.  Its
      contact is the first falling root of f(t) = y(t) - a - y_w(t)
      (:func:`vibrating_floor_time`); the wall law takes the contact point's
      velocity relative to the floor, so v_y' = v_w - e_w (v_y - v_w).  The top
      wall stays flat and fixed.
    """

    name: str = "channel"
    disk_event_kinds: int = 2
    tangential: bool = False
    conserves_energy: bool = True
    bumps: bool = False
    slides: bool = False        # bumps that slide with the walls (walls="bumpy:U")
    bump_window: int = 2
    vibrates: bool = False      # a floor oscillating in y (walls="vibrated:A:F")

    @property
    def horizons(self) -> bool:
        """Whether the channel has horizon events (re-predictions, no contact)."""
        return self.bumps or self.vibrates

    def _bump_speeds(self, g):
        """(bottom, top) x velocities of the bump rows: -U/2 and +U/2."""
        return -g.walls[2], g.walls[2]

    def at_clock(self, g: Geometry, clock) -> Geometry:
        """With sliding bumps, the rows' shifts at ``clock`` after the reset; with a
        vibrating floor, its phase then."""
        if self.slides:
            bottom, top = self._bump_speeds(g)
            g = g._replace(bump_offset=jnp.stack([g.bump_offset[0] + bottom * clock,
                                                  g.bump_offset[1] + top * clock]))
        if self.vibrates:
            g = g._replace(wall_phase=g.wall_phase + g.walls[8] * clock)
        return g

    def advance_phase(self, g: Geometry, clock):
        """The vibrating floor's phase at ``clock`` after the reset, mod 2 pi (``g``
        holds the reset's)."""
        theta = self.at_clock(g, clock).wall_phase
        return theta - TWO_PI * jnp.floor(theta / TWO_PI)

    @staticmethod
    def floor_motion(g: Geometry):
        """(y_w, v_w): the vibrating floor's height and velocity at ``g``'s phase."""
        amplitude, omega = g.walls[7], g.walls[8]
        return (amplitude * (1.0 + jnp.sin(g.wall_phase)),
                amplitude * omega * jnp.cos(g.wall_phase))

    def advance_bumps(self, g: Geometry, clock):
        """The rows' shifts at ``clock`` after the reset, mod the spacing (``g`` holds
        the reset's)."""
        shifted = self.at_clock(g, clock).bump_offset
        spacing = g.walls[5]
        return shifted - spacing * jnp.floor(shifted / spacing)

    def _bump_frame(self, g, side, x, vx):
        """x and v_x of a disk relative to a bump row (``side`` 0 bottom, 1 top), and
        the row's velocity."""
        if not self.slides:
            return x, vx, 0.0
        speed = self._bump_speeds(g)[side]
        return x - g.bump_offset[side], vx - speed, speed

    def fall(self, g: Geometry, y0, vy0, t):
        """(y, v_y) at time t after the last clock reset of a disk kept as (y0, v0)."""
        if not self.gravity:
            return y0 + vy0 * t, vy0
        accel = g.walls[3]
        return y0 + (vy0 - 0.5 * accel * t) * t, vy0 - accel * t

    @staticmethod
    def geometry(box_length, reach=1.0, walls=None) -> Geometry:
        box_length = jnp.asarray(box_length)
        return Geometry(box_length, 1.0 / box_length, reach, walls=walls)

    @staticmethod
    def minimum_image(g: Geometry, dx, dy):
        """The x image; y as it is, written dy - L round(0 dy) (= dy exactly): the same
        operations as the periodic y image, so that XLA contracts the row's
        multiply-adds the same way in both layouts (with a bare dy the one-replica
        and batched rows differed in the last bit, measured)."""
        return (dx - g.box_length * jnp.round(dx * g.inv_box),
                dy - g.box_length * jnp.round(dy * 0.0))

    @staticmethod
    def wrap(g: Geometry, x, y):
        sx = jnp.floor(x * g.inv_box)
        return x - g.box_length * sx, y, sx, jnp.zeros_like(y)

    @staticmethod
    def pair_horizon(g: Geometry, rx, ry, dvx, dvy):
        """tau_safe = (L - D - sign(v_x) r_x) / |v_x| as num / den (den = 0: the pair
        never meets another image)."""
        ax = jnp.abs(dvx)
        gx = g.box_length - g.reach - jnp.where(dvx >= 0, rx, -rx)
        return jnp.where(ax > 0, gx, 1.0), ax

    def disk_event(self, g: Geometry, x0, y0, vx, vy, clock, radius, tolerance):
        """(time after ``clock``, kind) of the disk's next own event: a flat wall's
        contact, and with bumps a bump's contact or a bump horizon.  The disk moves at
        (vx, vy) from (x0, y0) at the last clock reset (the loop's x0 form; any
        shape; ``radius`` a = d/2, a scalar or the same shape).

        The flat contact is at t = (y0 - a) / (-vy) (bottom) or (L - a - y0) / vy
        (top), minus the clock: a quotient and a difference, no product to fuse
        into a multiply-add, so both layouts round it alike.  A centre found more
        than ``tolerance`` (d) beyond its contact height at ``clock`` is an
        overlap: the time is then s - 2 < 0 with s = ((a + gap) / a)^2 the
        squared distance to the wall in radii (the event rows' convention, whose
        overlaps read as squared distance - 2), which flags the replica."""
        if self.vibrates:
            return self._vibrating_event(g, y0, vy, clock, radius, tolerance)
        if self.gravity:
            time, kind = self._falling_event(g, y0, vy, clock, radius, tolerance)
        else:
            down = vy < 0
            gap0 = jnp.where(down, y0 - radius, (g.box_length - radius) - y0)
            speed = jnp.abs(vy)
            hit = jnp.where(speed > 0, gap0 / jnp.where(speed > 0, speed, 1.0), jnp.inf)
            time = jnp.maximum(hit - clock, 0.0)
            y = y0 + vy * clock
            time = self._overlap(g, time, y, radius, tolerance)
            kind = jnp.where(down, WALL_BOTTOM, WALL_TOP).astype(jnp.int32)
        if not self.bumps:
            return time, kind
        if self.gravity:
            # the disk's height and v_y now; no bump event after the flat contact matters
            y_now, vy_now = self.fall(g, y0, vy, clock)
            bump_time, bump_kind = self._bump_event(g, x0 + vx * clock, y_now, vx, vy_now,
                                                    radius, tolerance, limit=time)
        else:
            bump_time, bump_kind = self._bump_event(g, x0 + vx * clock, y0 + vy * clock, vx,
                                                    vy, radius, tolerance)
        first = bump_time < time
        return jnp.where(first, bump_time, time), jnp.where(first, bump_kind, kind)

    def _bump_event(self, g, x, y, vx, vy, radius, tolerance, limit=None):
        """The earliest bump contact or bump horizon of a disk at (x, y) now.

        The bumps of a wall are fixed disks of radius r_b centred on the wall's
        line at x_j = j s (s = L / M, ``walls[5]``, r_b ``walls[6]``).  A disk
        can touch one only within R = a + r_b of the line (the wall's *zone*).
        Outside the zone, the next bump event is the zone's entry (a horizon, no
        kick), reached only moving towards the wall (the zone reaches R + m
        beyond the line, m = ``tolerance``, so that its edges cannot trap a
        disk in zero-time horizons).  Inside, it is the
        earliest of the contacts with the bumps j0 - K .. j0 + K around the
        nearest one j0 and a horizon at min((s/2) / |v_x|, the zone's exit).
        Until the horizon the disk's x stays within s/2 of its x now, so every
        bump it can touch lies within s/2 + R of it, hence within K = floor(1 +
        R/s) of j0 (``bump_window``, static): the candidates are complete, and
        the entry bounds every bump contact (the engine's invariant).  Contact
        times are the pairs' cancellation-free root with sigma = R.

        Under gravity (v_y the disk's now, ``limit`` its flat contact's time, which
        is finite: every disk falls to the floor) the zone's entry and exit are the
        times to fall or rise to its edges (:func:`fall_time`, :func:`rise_time`;
        the bottom zone is entered falling, possibly after rising first, and left
        rising, the top one the other way round), the window along x is unchanged
        (x stays linear), and a contact is the first root of a quartic
        (:func:`falling_contact_time`: the bump is at rest and the disk falls, so
        the bump accelerates at +g along y relative to it), sought up to
        min(horizon, limit): the disk's path changes at either."""
        spacing, bump_radius = g.walls[5], g.walls[6]
        reach = radius + bump_radius
        best_t, best_k = None, None
        falling, rows = [], []          # under gravity: (rx, ry, ux, uy, limit), (horizon, kind)
        for row, (side, line, kind) in enumerate(((1.0, 0.0, BUMP_BOTTOM),
                                                  (-1.0, g.box_length, BUMP_TOP))):
            x_row, vx_row, _ = self._bump_frame(g, row, x, vx)
            height = side * (y - line)                   # distance from the wall's line
            toward = side * vy < 0
            speed = jnp.abs(vy)
            safe = jnp.where(speed > 0, speed, 1.0)
            # the zone is height < R + m with a margin m (the overlap tolerance, ~1e4
            # round-offs): entered at R + m/2, left at R + 2m, so that neither
            # horizon can fall back to zero time at the zone's edge
            margin = tolerance
            if self.gravity:
                # the first prediction passes an infinite tolerance (overlaps are left
                # to the first event): the zones must stay disjoint for the one-row
                # search below, so their margin is then 0
                margin = jnp.where(jnp.isfinite(tolerance), tolerance, 0.0)
            inside = height < reach + margin
            if self.gravity:
                accel = g.walls[3]
                gap_in = jnp.maximum(height - (reach + 0.5 * margin), 0.0)
                gap_out = jnp.maximum((reach + 2.0 * margin) - height, 0.0)
                if row == 0:      # the floor's zone: entered falling, left rising
                    entry, exit_ = fall_time(gap_in, vy, accel), rise_time(gap_out, vy, accel)
                else:             # the ceiling's: entered rising, left falling
                    entry, exit_ = rise_time(gap_in, vy, accel), fall_time(gap_out, vy, accel)
                entry = jnp.where(inside, jnp.inf, entry)
                exit_ = jnp.where(inside, exit_, jnp.inf)
            else:
                entry = jnp.where(toward & ~inside & (speed > 0),
                                  (height - (reach + 0.5 * margin)) / safe, jnp.inf)
                exit_ = jnp.where(~toward & inside & (speed > 0),
                                  ((reach + 2.0 * margin) - height) / safe, jnp.inf)
            ax = jnp.abs(vx_row)
            window = jnp.where(ax > 0, 0.5 * spacing / jnp.where(ax > 0, ax, 1.0), jnp.inf)
            horizon = jnp.where(inside, jnp.minimum(window, exit_), entry)
            j0 = jnp.round(x_row / spacing)
            contact = jnp.full_like(horizon, jnp.inf)
            if self.gravity:
                # the candidates go to one vectorised quartic search below
                for k in range(-self.bump_window, self.bump_window + 1):
                    rx = (j0 + k) * spacing - x_row
                    rx = rx - g.box_length * jnp.round(rx * g.inv_box)
                    falling.append((rx, line - y, -vx_row, -vy, jnp.minimum(horizon, limit)))
                rows.append((horizon, kind, inside))
                continue
            for k in range(-self.bump_window, self.bump_window + 1):
                rx = (j0 + k) * spacing - x_row
                rx = rx - g.box_length * jnp.round(rx * g.inv_box)
                ry = line - y
                # in the row's frame the bump is at rest: the relative velocity is -v
                b = -(rx * vx_row + ry * vy)
                excess = rx * rx + ry * ry - reach * reach
                cross = -(rx * vy - ry * vx_row)
                disc = (vx_row * vx_row + vy * vy) * reach * reach - cross * cross
                hit = (b < 0) & (disc >= 0)
                q = jnp.sqrt(jnp.where(hit, disc, 1.0)) - b
                t = jnp.where(hit, jnp.maximum(excess, 0.0) / q, jnp.inf)
                dist = jnp.sqrt(jnp.maximum(rx * rx + ry * ry, 0.0))
                # an overlap beyond the tolerance: the squared distance in R minus 2 (< 0)
                t = jnp.where(dist < reach - tolerance, jnp.square(dist / reach) - 2.0, t)
                contact = jnp.minimum(contact, t)
            best_t, best_k = _earlier_bump_event(best_t, best_k, contact, horizon, kind)
        if self.gravity:
            # Only one row's candidates are searched: a row's contacts can only come
            # inside its zone (outside, its horizon is the entry, before any of them),
            # and the zones are disjoint, so the floor's row where the disk is in its
            # zone, else the ceiling's (which finds nothing before its entry where the
            # disk is in neither).  Candidates on a last axis: per-disk and
            # per-replica numbers follow.
            last = lambda a: jnp.expand_dims(a, -1) if jnp.ndim(a) else a
            width = 2 * self.bump_window + 1
            low = rows[0][2]
            picked = [tuple(jnp.where(low, b, t) for b, t in zip(bottom, top))
                      for bottom, top in zip(falling[:width], falling[width:])]
            rx, ry, ux, uy, until = (jnp.stack(jnp.broadcast_arrays(*c), axis=-1)
                                     for c in zip(*picked))
            span = last(reach)
            t = falling_contact_time(rx, ry, ux, uy, last(g.walls[3]), span, until)
            dist = jnp.sqrt(jnp.maximum(rx * rx + ry * ry, 0.0))
            t = jnp.where(dist < span - last(tolerance), jnp.square(dist / span) - 2.0, t)
            contact = jnp.min(t, axis=-1)
            for row, (horizon, kind, _) in enumerate(rows):
                mine = low if row == 0 else ~low
                best_t, best_k = _earlier_bump_event(best_t, best_k,
                                                     jnp.where(mine, contact, jnp.inf),
                                                     horizon, kind)
        return best_t, best_k

    @staticmethod
    def _overlap(g, time, y, radius, tolerance, floor=None):
        """``time``, or the overlap code (squared distance in radii - 2 < 0) where the
        centre is more than ``tolerance`` past a wall (the bottom one at ``floor``: a
        vibrating floor's height; None: the line y = 0, traced as before)."""
        above = y - radius if floor is None else y - radius - floor
        near = jnp.minimum(above, (g.box_length - radius) - y)
        return jnp.where(near < -tolerance, jnp.square(1.0 + near / radius) - 2.0, time)

    def _falling_event(self, g, y0, vy0, clock, radius, tolerance):
        """Wall times under gravity g > 0 from the height h = y - a above the floor and
        H = L - a - y below the ceiling at ``clock`` (v = v_y then):
        the floor at tau = (v + s) / g, s = sqrt(v^2 + 2 g h), written 2 h / (s - v)
        where v < 0 (no cancellation either way); the ceiling, reached only if
        v > 0 and v^2 >= 2 g H, first at its smaller root 2 H / (v + sqrt(v^2 - 2 g H))
        (:func:`fall_time`, :func:`rise_time`)."""
        accel = g.walls[3]
        y, v = self.fall(g, y0, vy0, clock)
        h = jnp.maximum(y - radius, 0.0)
        ceiling = jnp.maximum((g.box_length - radius) - y, 0.0)
        floor_time = fall_time(h, v, accel)
        ceiling_time = rise_time(ceiling, v, accel)
        top = ceiling_time < floor_time
        time = jnp.where(top, ceiling_time, floor_time)
        return self._overlap(g, time, y, radius, tolerance), jnp.where(
            top, WALL_TOP, WALL_BOTTOM).astype(jnp.int32)

    def _vibrating_event(self, g, y0, vy0, clock, radius, tolerance):
        """Wall times with a vibrating floor (``g`` at the clock: its phase now) from
        the disk's height y and v_y now: the fixed ceiling's as for flat walls
        (:func:`rise_time` under gravity); the floor's contact is sought only within
        its zone, below its highest point 2 A (+ the margin m = ``tolerance``, as for
        bumps, so that the zone's edge cannot trap a disk in zero-time horizons);
        outside, the next floor event is the zone's entry at 2 A + m / 2 (a
        horizon).  Inside, :func:`vibrating_floor_time` searches up to one period or
        the ceiling's contact, whichever is first, and where it finds no contact the
        window's end is a horizon."""
        accel = g.walls[3] if self.gravity else jnp.zeros_like(g.walls[3])
        amplitude, omega = g.walls[7], g.walls[8]
        y, v = self.fall(g, y0, vy0, clock)
        ceiling = jnp.maximum((g.box_length - radius) - y, 0.0)
        if self.gravity:
            ceiling_time = rise_time(ceiling, v, accel)
        else:
            ceiling_time = jnp.where(v > 0, ceiling / jnp.where(v > 0, v, 1.0), jnp.inf)
        # the first prediction passes an infinite tolerance: no margin then
        margin = jnp.where(jnp.isfinite(tolerance), tolerance, 0.0)
        above = y - radius - 2.0 * amplitude            # the height over the floor's top
        inside = above < margin
        gap_in = jnp.maximum(above - 0.5 * margin, 0.0)
        if self.gravity:
            entry = fall_time(gap_in, v, accel)
        else:
            entry = jnp.where(v < 0, gap_in / jnp.where(v < 0, -v, 1.0), jnp.inf)
        until = jnp.where(inside, jnp.minimum(TWO_PI / omega, ceiling_time), 0.0)
        contact = vibrating_floor_time(y - radius, v, accel, amplitude, omega, g.wall_phase,
                                       until)
        hit = inside & jnp.isfinite(contact)
        floor_time = jnp.where(inside, jnp.where(hit, contact, until), entry)
        top = ceiling_time <= floor_time
        time = jnp.where(top, ceiling_time, floor_time)
        kind = jnp.where(top, WALL_TOP, jnp.where(hit, WALL_BOTTOM, DISK_HORIZON))
        floor_height, _ = self.floor_motion(g)
        return (self._overlap(g, time, y, radius, tolerance, floor_height),
                kind.astype(jnp.int32))

    def contact_normal(self, g: Geometry, kind, x, y):
        """(n_x, n_y) of a contact of ``kind`` at the centre (x, y): the flat walls'
        normals into the gas, or the unit vector from the touched bump's centre
        (the nearest of j0 - 1 .. j0 + 1: every other bump is at least R away)."""
        flat_ny = jnp.where(wall_side(kind) == WALL_BOTTOM, 1.0, -1.0)
        if not self.bumps:
            return jnp.zeros_like(flat_ny), flat_ny
        spacing = g.walls[5]
        line = jnp.where(wall_side(kind) == WALL_BOTTOM, 0.0, g.box_length)
        if self.slides:
            x = jnp.where(wall_side(kind) == WALL_BOTTOM, self._bump_frame(g, 0, x, 0.0)[0],
                          self._bump_frame(g, 1, x, 0.0)[0])
        j0 = jnp.round(x / spacing)
        best, bx, by = None, None, None
        for k in (-1, 0, 1):
            rx = x - (j0 + k) * spacing
            rx = rx - g.box_length * jnp.round(rx * g.inv_box)
            ry = y - line
            d2 = rx * rx + ry * ry
            if best is None:
                best, bx, by = d2, rx, ry
            else:
                closer = d2 < best
                best, bx, by = (jnp.where(closer, d2, best), jnp.where(closer, rx, bx),
                                jnp.where(closer, ry, by))
        norm = jnp.sqrt(best)
        bump = (kind == BUMP_BOTTOM) | (kind == BUMP_TOP)
        return (jnp.where(bump, bx / jnp.where(bump, norm, 1.0), 0.0),
                jnp.where(bump, by / jnp.where(bump, norm, 1.0), flat_ny))

    def apply_disk_event(self, g: Geometry, kind, x, y, vx, vy, spin=None, radius=None,
                         inertia=None) -> WallKick:
        """The wall law (class docstring) for a contact of ``kind`` by a disk at (x, y),
        in float64: with n the contact's normal into the gas (flat: (0, +-1); a
        bump's: from its centre), t = z x n, the contact point's velocity relative
        to the wall g = v - U_w e_x + omega a (n_y, -n_x) (U_w = -/+ U/2 on the
        bottom/top wall, bumps at rest), dv = -(1 + e_w) g_n n - (1 + beta_w) K g_t t
        (K = 1, or q/(1 + q) for rough disks, which turn by d omega = -dv.t/(q a));
        e_w = 1 below the threshold speed.  A bump horizon changes nothing."""
        wide = jnp.float64
        w = [g.walls[i].astype(wide) for i in range(5)]
        restitution, roughness, half_speed, threshold = w[0], w[1], w[2], w[4]
        vx_w, vy_w = vx.astype(wide), vy.astype(wide)
        nx, ny = self.contact_normal(g, kind, x, y)
        nx, ny = nx.astype(wide), ny.astype(wide)
        bottom = wall_side(kind) == WALL_BOTTOM
        wall_vx = jnp.zeros_like(vx_w)
        if self.tangential or self.slides:
            # the surface's velocity: a flat wall's (it only acts tangentially) or a
            # sliding bump row's
            moving = (kind == WALL_BOTTOM) | (kind == WALL_TOP)
            if self.slides:
                moving = moving | (kind == BUMP_BOTTOM) | (kind == BUMP_TOP)
            wall_vx = jnp.where(moving, jnp.where(bottom, -half_speed, half_speed), 0.0)
        gx, gy = vx_w - wall_vx, vy_w
        if self.vibrates:
            # relative to the floor, which moves along y at v_w = A omega cos(theta)
            floor_vy = (g.walls[7].astype(wide) * g.walls[8].astype(wide)
                        * jnp.cos(g.wall_phase.astype(wide)))
            gy = gy - jnp.where(kind == WALL_BOTTOM, floor_vy, 0.0)
        a = None
        if spin is not None:
            a = radius.astype(wide) if radius is not None else 0.5
            gx = gx + spin.astype(wide) * a * ny
            gy = gy - spin.astype(wide) * a * nx
        g_n = gx * nx + gy * ny
        # below the scene's threshold speed a contact is elastic (as for pairs): with
        # gravity a disk would otherwise bounce ever lower, infinitely often
        restitution = jnp.where(jnp.abs(g_n) < threshold, 1.0, restitution)
        active = kind != DISK_HORIZON
        normal = jnp.where(active, -(1.0 + restitution) * g_n, 0.0)
        dvx, dvy = normal * nx, normal * ny
        if not self.tangential:
            return WallKick(dvx, dvy, None if spin is None else jnp.zeros_like(dvx))
        tx, ty = -ny, nx
        g_t = gx * tx + gy * ty
        factor = 1.0
        if spin is not None:
            q = inertia.astype(wide)
            factor = q / (1.0 + q)
        tangent = jnp.where(active, -(1.0 + roughness) * factor * g_t, 0.0)
        dvx, dvy = dvx + tangent * tx, dvy + tangent * ty
        if spin is None:
            return WallKick(dvx, dvy)
        return WallKick(dvx, dvy, -tangent / (q * a))


def boundary_for(scene) -> Periodic:
    """The boundary a scene compiles: Lees-Edwards where it shears, a channel where it
    has walls, else the periodic box."""
    if getattr(scene, "shear_rate", 0.0):
        return LEES_EDWARDS
    if getattr(scene, "walled", False):
        bumps = scene.bumpy
        window = 2
        if bumps:
            # K = floor(1 + R / s) with R the largest contact distance to a bump
            reach = 0.5 * scene.reach + 0.5 * scene.bump_diameter
            window = int(math.floor(1.0 + reach / scene.bump_spacing))
        return Channel(tangential=scene.wall_roughness > -1.0,
                       conserves_energy=scene.walls_conserve_energy and not scene.gravity,
                       gravity=scene.gravity > 0, bumps=bumps,
                       slides=bumps and scene.wall_speed != 0.0,
                       disk_event_kinds=5 if bumps or scene.vibrated else 2,
                       bump_window=window, vibrates=scene.vibrated)
    return PERIODIC


def streaming_velocity(y, shear_rate, box_length):
    """The streaming profile u_x = gamma (y - L/2) of a sheared cell (zero mean over
    the cell, so a gas at rest in it has no net momentum); y in [0, L) wrapped."""
    return shear_rate * (y - 0.5 * box_length)


def minimum_image_np(delta, box_length):
    """NumPy minimum image, for host-side checks (same convention as :class:`Periodic`)."""
    return delta - box_length * np.round(delta / box_length)


def neighbour_pairs_np(positions, box_length, cutoff):
    """All pairs (i < j) closer than ``cutoff`` through the periodic box, with their
    minimum-image displacements x_j - x_i: ``(i, j, delta)``.  Host-side NumPy
    with a cell grid (cells at least ``cutoff`` wide): O(N) time and memory."""
    pos = np.asarray(positions, dtype=np.float64)
    n = pos.shape[0]
    cells = max(1, int(box_length // cutoff))
    side = box_length / cells
    cx = np.minimum((pos[:, 0] / side).astype(np.int64), cells - 1)
    cy = np.minimum((pos[:, 1] / side).astype(np.int64), cells - 1)
    cell = cx * cells + cy
    order = np.argsort(cell, kind="stable")
    counts = np.bincount(cell, minlength=cells * cells)
    capacity = int(counts.max())
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    table = np.full((cells * cells, capacity), -1, np.int64)
    table[cell[order], np.arange(n) - start[cell[order]]] = order
    # with fewer than 3 cells per side a neighbour cell repeats: visit each offset once
    offsets = sorted({(ox % cells, oy % cells) for ox in (-1, 0, 1) for oy in (-1, 0, 1)})
    found_i, found_j, found_d = [], [], []
    for ox, oy in offsets:
        others = table[((cx + ox) % cells) * cells + (cy + oy) % cells]     # (N, capacity)
        i = np.repeat(np.arange(n), capacity)
        j = others.reshape(-1)
        keep = (j >= 0) & (j > i)
        i, j = i[keep], j[keep]
        d = minimum_image_np(pos[j] - pos[i], box_length)
        close = np.einsum("ij,ij->i", d, d) < cutoff * cutoff
        found_i.append(i[close]), found_j.append(j[close]), found_d.append(d[close])
    i, j, d = np.concatenate(found_i), np.concatenate(found_j), np.concatenate(found_d)
    # a pair may be seen through two offsets in a tiny box: keep it once
    _, unique = np.unique(i * n + j, return_index=True)
    return i[unique], j[unique], d[unique]
