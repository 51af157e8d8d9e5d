"""Numerical stability of jaxdem on stiff and extreme cases: the stability suite.

Public: :func:`cases` (the case list, each a :class:`Case` with ``run() -> row``),
:func:`run_cases`, :func:`markdown`, :func:`float32_safe_range` and :func:`main`
(the command line of ``scripts/stability.py``); ``tests/test_stability.py``
runs the quick cases.

Every case records the same health numbers -- status codes of the replicas,
relative energy drift, total momentum |P|/(m psi^(1/2)), the smallest pair
separation seen (reported as the deficit 1 - r_min/d), the number of NaN/inf
entries in the final state and observables, events per collision (stale and
horizon events; a stall shows up as a large ratio or an ``event_budget``
status) -- plus the case's own physics checks, and a verdict:

* ``PASS``: every check holds;
* ``FAIL``: a check failed -- the reasons are listed in the ``notes`` column
  and again at the end of the output.  Failures are never hidden.
* ``PASS (expected <status>)``: the case is *supposed* to end with a non-OK
  status (all disks at rest -> ``no_event``; a pair that never touches ->
  ``event_budget``), and it does.

Groups
------
dense      nu = 0.68, 0.70, 0.72: the initial state is reached (lattice, then
           melted), no overlap or stall, Z finite and within a plausible band of
           the hard-disk equation of state (Z ~ 9-11 near the fluid-solid
           transition; Henderson's eq. 11 overestimates there), and the virial
           pressure agrees with the pressure implied by the collision rate,
           Z_omega = 1 + omega sqrt(pi)/4 (an exact identity for equilibrium
           hard disks, independent of any equation of state).
dilute     nu = 0.001 and 0.015 in boxes smaller than, a few and many mean free
           paths (lambda = 0.2777/(nu g0) d): Z and lambda against kinetic theory.
thermal    BiFo = 1e-6 .. 1e6 plus sigma = 0 and sigma = inf in one run: every k
           finite, k(sigma = 0) = 0 exactly, k(sigma = inf) = k(BiFo -> 0), the
           BiFo >> 1 limit k -> nu sigma psi^(1/2), monotone decrease in BiFo.
geometry   grazing collisions at impact parameters 1 - 1e-3 .. 1 + 1e-12 (with
           the analytic deflection), three disks touching at one instant
           (symmetric 120 degree approach), a Newton's cradle (zero-time collision
           chain), disks at rest, a collision across the periodic corner, N = 2.
           Cases already in tests/test_engine.py are referenced, not repeated.
float32    the same health numbers over nu = 0.001 .. 0.72 in float32: what
           breaks first, and where (see the printed "float32 safe range").
length     (full mode only) 1e7 collisions in one replica, float64 and float32:
           energy drift, momentum, precision of the clock and of the positions.

    python scripts/stability.py --quick     # ~1 min on 2 cores
    python scripts/stability.py             # full mode, ~2-3 min (adds dense N = 256,
                                            # nu = 0.001 with N = 4096, nu = 1e-4,
                                            # long float32 runs, 1e7 collisions)

Writes ``stability.csv`` and ``stability.md`` to ``--out`` (default results/)
and prints the markdown table.  Exit status 0 even when cases fail (the table
is the result); ``--strict`` exits 1 if any case failed.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import sys
import time
from typing import Callable

import jax
import numpy as np

from . import theory
from .driver import batched, event_budget, simulate
from .engine import init_state, run_chunk
from .scene import Scene
from .space import minimum_image_np
from .status import NAMES, Status, status_name

INF = float("inf")

#: Plausible Z = PA/(N m psi) of hard disks at the dense solid fractions: the fluid
#: branch at 0.68 (Z ~ 9-10), the liquid-hexatic coexistence near 0.70-0.716
#: (Z ~ 10.3, Bernard & Krauth 2011) and the hexatic/solid at 0.72; small periodic
#: boxes add a van der Waals-like loop of O(1) in Z.  Henderson's eq. 11 gives
#: 10.3, 11.8, 13.6 here and is known to overestimate above nu ~ 0.65.
DENSE_Z_BAND = {0.68: (8.5, 11.0), 0.70: (9.0, 12.0), 0.72: (9.0, 13.0)}

COLUMNS = ["case", "group", "dtype", "n", "nu", "box_length", "box_over_lambda", "replicas",
           "collisions_per_replica", "status", "energy_drift", "momentum",
           "min_separation_deficit", "nan_count", "events_per_collision", "metrics",
           "verdict", "notes", "seconds"]


@dataclasses.dataclass
class Case:
    name: str
    group: str
    run: Callable[[], dict]
    quick: bool = True      # part of --quick (and of tests/test_stability.py)
    full: bool = True       # part of the full mode


# --------------------------------------------------------------------------- helpers


def _tol(dtype):
    return Scene(2, 0.01, dtype=dtype).tolerance


def _status_string(status) -> str:
    status = np.atleast_1d(np.asarray(status))
    counts = {}
    for code in status:
        name = status_name(code)
        counts[name] = counts.get(name, 0) + 1
    return ",".join(f"{k}:{v}" for k, v in sorted(counts.items(), key=lambda kv: kv[0] != "ok"))


def _nonfinite(*arrays) -> int:
    return int(sum(np.size(a) - np.count_nonzero(np.isfinite(np.asarray(a, np.float64)))
                   for a in arrays))


def _all_pairs_min_distance(positions, box_length) -> float:
    """Smallest minimum-image pair distance of one replica's final positions (NumPy, float64)."""
    pos = np.asarray(positions, np.float64)
    n = pos.shape[0]
    best = np.inf
    for start in range(0, n, 512):
        d = minimum_image_np(pos[start:start + 512, None, :] - pos[None, :, :], box_length)
        d2 = np.einsum("ijk,ijk->ij", d, d)
        rows = np.arange(start, min(start + 512, n))
        d2[rows - start, rows] = np.inf
        best = min(best, float(d2.min()))
    return math.sqrt(best)


def _lambda_kt(nu):
    return float(theory.mean_free_path(nu))


def _row(name, group, scene, replicas, collisions, status, energy_drift, momentum, min_sep,
         nan_count, events_per_collision, metrics, failures, seconds, expected_status=None,
         notes=""):
    tol = scene.tolerance
    deficit = 1.0 - float(min_sep)
    if nan_count:
        failures.append(f"{nan_count} NaN/inf entries")
    if not math.isnan(deficit) and deficit > tol:
        failures.append(f"overlap: 1 - r_min = {deficit:.3g} > tolerance {tol:g}")
    verdict = "FAIL" if failures else "PASS"
    if not failures and expected_status:
        verdict = f"PASS (expected {expected_status})"
    note = "; ".join(failures + ([notes] if notes else []))
    return {
        "case": name, "group": group, "dtype": scene.dtype, "n": scene.n_disks,
        "nu": scene.solid_fraction, "box_length": scene.box_length,
        "box_over_lambda": scene.box_length / _lambda_kt(scene.solid_fraction),
        "replicas": replicas, "collisions_per_replica": collisions, "status": status,
        "energy_drift": energy_drift, "momentum": momentum, "min_separation_deficit": deficit,
        "nan_count": nan_count, "events_per_collision": events_per_collision,
        "metrics": metrics, "verdict": verdict, "notes": note, "seconds": seconds,
    }


def _events_per_collision(scene, state):
    """Events per collision over one more chunk of N collisions from ``state`` (batched)."""
    m = max(scene.n_disks, 16)
    _, tally = batched(run_chunk(scene))(state, np.int32(m), np.int32(event_budget(m, scene)))
    events = np.asarray(tally.events, np.float64)
    collisions = np.asarray(tally.collisions, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.sum(events) / np.sum(collisions))


def _ensemble(name, group, scene, replicas, cpp, equilibrate, seed, checks, notes="",
              allowed_status=(Status.OK,), drift_limit=None, momentum_limit=None):
    """Run ``simulate`` and the generic checks; ``checks(result, summary, failures) -> metrics``."""
    t0 = time.perf_counter()
    failures = []
    try:
        result = simulate(scene, replicas=replicas, collisions_per_particle=cpp,
                          equilibrate=equilibrate, seed=seed, progress=False)
    except ValueError as exc:  # refused up front (float32 range) or unreachable state
        if "float32" in str(exc):
            raise  # reported by run_cases as REJECTED up front
        failures.append(f"simulate raised ValueError: {exc}")
        return _row(name, group, scene, replicas, 0, "not run", math.nan, math.nan, math.nan, 0,
                    math.nan, "", failures, time.perf_counter() - t0, notes=notes)
    s = result.summary()
    healthy = result.healthy
    bad = [int(c) for c in result.status if int(c) not in allowed_status]
    if bad:
        failures.append(f"status {_status_string(result.status)}")
    pr = result.per_replica
    drift = float(np.max(np.abs(pr["energy_drift"])))
    mom = float(np.max(pr["momentum"]))
    dtype = scene.dtype
    drift_limit = drift_limit if drift_limit is not None else (1e-11 if dtype == "float64" else 1e-4)
    momentum_limit = momentum_limit if momentum_limit is not None else (
        1e-10 if dtype == "float64" else 1e-3)
    if not drift <= drift_limit:
        failures.append(f"|energy drift| {drift:.3g} > {drift_limit:g}")
    if not mom <= momentum_limit:
        failures.append(f"|P| {mom:.3g} > {momentum_limit:g}")
    min_sep = float(np.min(pr["min_separation"]))
    final = np.asarray(result.final_state.position)
    final_ok = ""
    if scene.n_disks <= 1024:
        final_min = [_all_pairs_min_distance(final[r], scene.box_length) for r in range(replicas)]
        min_sep = min(min_sep, min(final_min))
        if not np.all(healthy):   # did the replicas still OK hide an overlap the events missed?
            ok_min = min([d for d, h in zip(final_min, healthy) if h], default=math.nan)
            final_ok = f"; all-pairs r_min of the final state: OK replicas {ok_min:.6g}, " \
                       f"flagged {min(d for d, h in zip(final_min, healthy) if not h):.4g}"
    in_box = np.all((final >= 0) & (final < scene.box_length))
    if not in_box:
        failures.append("final positions outside [0, L)")
    obs = [pr[k][healthy] for k in ("mean_free_path", "collision_frequency", "pressure")]
    nan_count = _nonfinite(final, result.final_state.velocity, *obs)
    epc = _events_per_collision(scene, result.final_state) if np.any(healthy) else math.nan
    # simulate() allows 64 events per collision (driver.event_budget) before it flags
    # EVENT_BUDGET; more than half of that is reported as a (near-)stall.
    if not epc < 32:
        failures.append(f"{epc:.3g} events per collision (stall? the budget is 64)")
    metrics = checks(result, s, failures) + final_ok
    collisions = int(round(np.mean(pr["collisions"])))
    return _row(name, group, scene, replicas, collisions, _status_string(result.status), drift, mom,
                min_sep, nan_count, epc, metrics, failures, time.perf_counter() - t0, notes=notes)


def _sem(q):
    """Standard error, 0 when it is unknown (a single replica with too few chunks)."""
    return 0.0 if not math.isfinite(q["sem"]) else q["sem"]


def _fmt(q, digits=4):
    return f"{q['mean']:.{digits}g}+-{q['sem']:.2g}"


# --------------------------------------------------------------------------- dense


def _dense_checks(nu):
    def checks(result, s, failures):
        z = s["pressure"]
        omega = s["collision_frequency"]
        z_omega = 1.0 + omega["mean"] * math.sqrt(math.pi) / 4.0
        lo, hi = DENSE_Z_BAND[nu]
        if not (math.isfinite(z["mean"]) and math.isfinite(omega["mean"])):
            failures.append("Z or omega not finite")
        elif not lo <= z["mean"] <= hi:
            failures.append(f"Z = {z['mean']:.3f} outside the plausible band [{lo}, {hi}]")
        if math.isfinite(z["mean"]) and abs(z["mean"] - z_omega) > 4 * _sem(z) + 0.02 * z["mean"]:
            failures.append(f"virial Z {z['mean']:.4g} != collision-rate Z {z_omega:.4g}")
        return (f"Z={_fmt(z)} band[{lo},{hi}] Z_omega={z_omega:.4g} "
                f"Z_Henderson={s['theory']['pressure']:.4g} omega={_fmt(omega)}")
    return checks


def _dense(nu, n, replicas, cpp, equilibrate, dtype="float64"):
    def run():
        return _ensemble(f"dense nu={nu} N={n}", "dense", Scene(n, nu, dtype=dtype), replicas,
                         cpp, equilibrate, 0, _dense_checks(nu))
    return run


# --------------------------------------------------------------------------- dilute


def _dilute_checks(n):
    def checks(result, s, failures):
        z, lam = s["pressure"], s["mean_free_path"]
        th = s["theory"]
        excess, excess_th = z["mean"] - 1.0, th["pressure"] - 1.0
        if not abs(excess - excess_th) <= 4 * _sem(z) + 0.05 * excess_th:
            failures.append(f"Z - 1 = {excess:.4g} vs kinetic theory {excess_th:.4g}")
        ratio = lam["mean"] / th["mean_free_path"]
        if not abs(ratio - 1.0) <= 4 * _sem(lam) / th["mean_free_path"] + 0.03 + 1.0 / n:
            failures.append(f"lambda/lambda_kt = {ratio:.4f}")
        return (f"Z-1={excess:.4g}+-{z['sem']:.2g} (kt {excess_th:.4g}) "
                f"lambda/lambda_kt={ratio:.4f}+-{lam['sem'] / th['mean_free_path']:.2g}")
    return checks


def _dilute(nu, n, replicas, cpp, equilibrate, dtype="float64"):
    def run():
        scene = Scene(n, nu, dtype=dtype)
        return _ensemble(f"dilute nu={nu} N={n} (L={scene.box_length / _lambda_kt(nu):.2g} lambda)",
                         "dilute", scene, replicas, cpp, equilibrate, 0, _dilute_checks(n))
    return run


# --------------------------------------------------------------------------- thermal

THERMAL_BIFO = (1e-6, 1e-4, 1e-2, 1.0, 1e2, 1e4, 1e6)


def _thermal(dtype, replicas, cpp):
    def checks(result, s, failures):
        entries = s["conductivity"]
        k = np.array([e["k_flux"]["mean"] for e in entries])
        sem = np.array([e["k_flux"]["sem"] for e in entries])
        per = result.per_replica["k_flux"][result.healthy]   # (R_ok, C)
        n_b = len(THERMAL_BIFO)
        if not np.all(np.isfinite(k)) or not np.all(np.isfinite(per)):
            failures.append("non-finite k")
        k_zero, k_inf = k[n_b], k[n_b + 1]   # sigma = 0, sigma = inf
        if k_zero != 0.0:
            failures.append(f"k(sigma=0) = {k_zero!r} != 0")
        diff = per[:, n_b + 1] - per[:, 0]   # sigma = inf vs BiFo = 1e-6, same trajectories
        diff_tol = 4 * np.std(diff, ddof=1) / math.sqrt(len(diff)) + 1e-3 * abs(k_inf) + 1e-12
        if not abs(np.mean(diff)) <= diff_tol:
            failures.append(f"k(sigma=inf) - k(BiFo=1e-6) = {np.mean(diff):.3g}")
        small = entries[0]["k_ratio"]["mean"]
        if not 0.8 <= small <= 1.6:   # = nu D / k_eq16 = D / D_Enskog (~1.1 at nu = 0.3)
            failures.append(f"k(BiFo=1e-6)/k_eq16 = {small:.3g} outside [0.8, 1.6]")
        limits = []
        for c in (4, 5, 6):   # BiFo = 1e2, 1e4, 1e6: k -> nu sigma psi^(1/2) (1 - O(1/BiFo))
            e = entries[c]
            limit = s["nu"] * e["sigma"]
            r, r_sem = e["k_flux"]["mean"] / limit, e["k_flux"]["sem"] / limit
            limits.append(r)
            if not abs(r - 1.0) <= 0.02 + 4 * r_sem:
                failures.append(f"k/(nu sigma) = {r:.4g} at BiFo = {e['bifo']:g}")
        order = k[2:n_b]   # BiFo 1e-2 .. 1e6: strictly decreasing (differences >> noise)
        if not np.all(np.diff(order) < 0) or not np.all(order > 0):
            failures.append("k not positive and decreasing in BiFo above 1e-2")
        return (f"k(BiFo=1e-6..1e6)=[{', '.join(f'{v:.3g}' for v in k[:n_b])}] k(sigma=0)={k_zero:g} "
                f"k(sigma=inf)={k_inf:.4g}+-{sem[n_b + 1]:.2g} k/k_eq16(BiFo->0)={small:.3f} "
                f"k/(nu sigma)(1e2,1e4,1e6)=[{', '.join(f'{v:.4f}' for v in limits)}]")

    def run():
        scene = Scene(64, 0.3, dtype=dtype, bifo=THERMAL_BIFO, sigma=(0.0, INF))
        return _ensemble(f"thermal BiFo=1e-6..1e6, sigma=0,inf ({dtype})", "thermal", scene,
                         replicas, cpp, 20, 0, checks)
    return run


# --------------------------------------------------------------------------- geometry (engine level)

_CHUNKS = {}


def _chunk_fn(scene):
    key = (scene.n_disks, scene.dtype, scene.tolerance)
    if key not in _CHUNKS:
        _CHUNKS[key] = jax.jit(run_chunk(scene))
    return _CHUNKS[key]


def _scene_for_box(n, box_length, dtype):
    return Scene(n, n * math.pi / (4.0 * box_length**2), dtype=dtype)


def _engine_health(scene, vel0, state, tallies):
    """Generic health numbers of an engine-level run of one replica."""
    v0 = np.asarray(vel0, np.float64)
    v = np.asarray(state.velocity, np.float64)
    e0 = 0.5 * np.sum(v0**2)
    drift = (0.5 * np.sum(v**2) - e0) / e0 if e0 > 0 else 0.0
    psi = e0 / scene.n_disks
    mom = float(np.linalg.norm(v.sum(axis=0) - v0.sum(axis=0)) / math.sqrt(psi)) if psi > 0 else 0.0
    min_sq = min([float(t.min_separation_sq) for t in tallies] + [np.inf])
    min_sep = min(math.sqrt(min_sq), _all_pairs_min_distance(state.position, scene.box_length))
    events = sum(int(t.events) for t in tallies)
    collisions = sum(int(t.collisions) for t in tallies)
    epc = events / collisions if collisions else math.inf
    nan_count = _nonfinite(state.position, state.velocity)
    return drift, mom, min_sep, events, collisions, epc, nan_count


def _engine_case(name, n, box_length, dtype, pos, vel, steps, budget, check, expected_status=None,
                 notes=""):
    """Run ``steps`` chunks of one collision each (event budget ``budget`` per chunk)."""
    t0 = time.perf_counter()
    scene = _scene_for_box(n, box_length, dtype)
    chunk = _chunk_fn(scene)
    state = init_state(scene, np.asarray(pos, np.float64), np.asarray(vel, np.float64))
    tallies, times = [], []
    clock = 0.0
    for _ in range(steps):
        state, tally = chunk(state, 1, budget)
        tallies.append(tally)
        clock += float(tally.elapsed)
        times.append(clock)
        if int(state.status) != Status.OK:
            break
    drift, mom, min_sep, events, collisions, epc, nan_count = _engine_health(
        scene, vel, state, tallies)
    failures = []
    status = int(state.status)
    expected = {"no_event": Status.NO_EVENT, "event_budget": Status.EVENT_BUDGET}.get(
        expected_status, Status.OK)
    if status != expected:
        failures.append(f"status {NAMES[status]} (expected {NAMES[expected]})")
    limit = 1e-12 if dtype == "float64" else 1e-5
    if abs(drift) > limit:
        failures.append(f"|energy drift| {abs(drift):.3g} > {limit:g}")
    if mom > limit:
        failures.append(f"|P| change {mom:.3g} > {limit:g}")
    p = np.asarray(state.position)
    if not np.all((p >= 0) & (p < np.asarray(state.box_length))):
        failures.append("positions outside [0, L)")
    metrics = check(state, tallies, np.asarray(times), failures)
    return _row(name, "geometry", scene, 1, collisions, NAMES[status], drift, mom, min_sep,
                nan_count, epc, metrics, failures, time.perf_counter() - t0,
                expected_status=expected_status, notes=notes)


def _grazing(offset_exponent, dtype):
    """Disk 0 moving +x hits disk 1 (at rest) at impact parameter b = 1 + s 10^-e."""
    sign, e = offset_exponent
    b = 1.0 + sign * 10.0**-e if e is not None else 1.0
    L = 12.0
    pos = [[2.0, 5.0], [6.0, 5.0 + b]]
    vel = [[1.0, 0.0], [0.0, 0.0]]
    label = "b=1" if e is None else f"b=1{'+' if sign > 0 else '-'}1e-{e}"
    f = np.float32 if dtype == "float32" else np.float64
    b_eff = float(f(5.0 + b) - f(5.0))   # impact parameter as the dtype stores it
    misses = b_eff > 1.0

    def check(state, tallies, times, failures):
        v = np.asarray(state.velocity, np.float64)
        if misses:
            if any(int(t.collisions) for t in tallies):
                failures.append("a pair with b > 1 collided")
            if not np.allclose(v, vel):
                failures.append("velocities changed without a collision")
            return f"b_stored-1={b_eff - 1:.3g}: no contact ever; horizons only"
        x = math.sqrt(max(0.0, 1.0 - b_eff * b_eff))
        t_exp = 4.0 - x
        normal = np.array([x, b_eff])
        v1 = normal * normal[0]   # (v . n) n with v = (1, 0)
        v0 = np.array([1.0, 0.0]) - v1
        tol_v = 1e-9 if dtype == "float64" else 3e-3
        err_v = float(np.max(np.abs(v - np.stack([v0, v1]))))
        err_t = abs(times[0] - t_exp)
        if err_v > tol_v:
            failures.append(f"deflection error {err_v:.3g}")
        if err_t > (1e-9 if dtype == "float64" else 1e-5):
            failures.append(f"contact time error {err_t:.3g}")
        return f"b_stored-1={b_eff - 1:.3g} dv_err={err_v:.2g} t_err={err_t:.2g}"

    def run():
        return _engine_case(f"grazing {label}", 2, L, dtype, pos, vel, 1, 200, check,
                            expected_status="event_budget" if misses else None)
    return run


def _triple_120(dtype):
    """Three disks on an equilateral triangle, all moving to the centre at speed 1:
    all three pairs touch at the same instant (side 1 at t = (s - 1)/sqrt(3))."""
    L, s = 12.0, 3.0
    c = np.array([6.0, 6.0])
    ang = np.deg2rad([90.0, 210.0, 330.0])
    unit = np.stack([np.cos(ang), np.sin(ang)], -1)
    pos = c + unit * s / math.sqrt(3.0)
    vel = -unit
    t_contact = (s - 1.0) / math.sqrt(3.0)

    def check(state, tallies, times, failures):
        at_contact = int(np.sum(np.abs(times - t_contact) < 1e-6))
        if at_contact < 2:
            failures.append(f"only {at_contact} collisions at the contact instant")
        v = np.asarray(state.velocity, np.float64)
        return (f"{at_contact} collisions at t={t_contact:.6g}, then {len(times) - at_contact} more; "
                f"final speeds [{', '.join(f'{x:.3f}' for x in np.linalg.norm(v, axis=1))}]")

    def run():
        return _engine_case("three disks touching at one instant (120 deg)", 3, L, dtype, pos, vel,
                            12, 1000, check,
                            notes="collinear case: tests/test_engine.py::test_three_disks_colliding_at_one_instant")
    return run


def _cradle(dtype):
    """Disk 0 hits a resting row of three touching disks: a chain of zero-time collisions
    must hand the whole momentum to the last disk (equal masses, head-on)."""
    L = 14.0
    pos = [[2.0, 5.0], [5.0, 5.0], [6.0, 5.0], [7.0, 5.0]]
    vel = [[1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]

    def check(state, tallies, times, failures):
        v = np.asarray(state.velocity, np.float64)
        want = np.array([[0, 0], [0, 0], [0, 0], [1.0, 0]])
        err = float(np.max(np.abs(v - want)))
        if err > (1e-12 if dtype == "float64" else 1e-6):
            failures.append(f"final velocities off by {err:.3g}")
        if not np.all(np.abs(times - 2.0) < 1e-9):
            failures.append(f"collision times {times}")
        return f"3 collisions at t={times.tolist()}; v_err vs (0,0,0,1)={err:.2g}"

    def run():
        return _engine_case("Newton's cradle (zero-time chain)", 4, L, dtype, pos, vel, 3, 100, check)
    return run


def _at_rest(dtype, moving):
    """A 3 x 3 block of disks at rest; with ``moving`` one extra disk flies through them."""
    L = 12.0
    grid = [[2.0 + 2.5 * i, 2.0 + 2.5 * j] for i in range(3) for j in range(3)]
    pos = grid + ([[10.0, 10.7]] if moving else [])
    vel = [[0.0, 0.0]] * 9 + ([[-0.8, -0.6]] if moving else [])
    n = len(pos)

    def check(state, tallies, times, failures):
        if not moving:
            return "every disk at rest: nothing can happen"
        moving_now = int(np.sum(np.linalg.norm(np.asarray(state.velocity), axis=1) > 0))
        return f"{len(times)} collisions, {moving_now} of {n} disks moving"

    def run():
        if not moving:
            return _engine_case("all disks at rest", n, L, dtype, pos, vel, 1, 100, check,
                                expected_status="no_event",
                                notes="also tests/test_engine.py::test_disks_at_rest_give_no_event_status")
        return _engine_case("one disk moving among disks at rest", n, L, dtype, pos, vel, 200, 10_000,
                            check)
    return run


def _corner(dtype):
    """A pair colliding across the periodic corner (both x and y wrap); disk 0 sits on (0, 0)."""
    L = 10.0
    a = 1.0 / math.sqrt(2.0)
    pos = [[0.0, 0.0], [L - 2.0, L - 2.0], [5.0, 5.0]]
    vel = [[-a, -a], [a, a], [0.0, 0.0]]
    t_exp = (2.0 * math.sqrt(2.0) - 1.0) / 2.0

    def check(state, tallies, times, failures):
        err = abs(times[0] - t_exp)
        if err > (1e-12 if dtype == "float64" else 1e-6):
            failures.append(f"contact time {times[0]!r} vs {t_exp!r}")
        if tuple(np.asarray(tallies[0].last_pair)) != (0, 1):
            failures.append(f"first pair {tuple(np.asarray(tallies[0].last_pair))}")
        return f"contact across the corner at t={times[0]:.15g} (exact {t_exp:.15g})"

    def run():
        return _engine_case("collision across the periodic corner", 3, L, dtype, pos, vel, 50, 10_000,
                            check, notes="edge x = 0: tests/test_engine.py::test_disk_exactly_on_the_periodic_boundary")
    return run


def _two_disks(dtype, replicas, cpp):
    def checks(result, s, failures):
        return f"Z={_fmt(s['pressure'])} (N = 2: a Sinai billiard, no theory value)"

    def run():
        return _ensemble("N=2 (Hunt velocities, zero momentum)", "geometry",
                         Scene(2, 0.1, dtype=dtype), replicas, cpp, 0, 0, checks,
                         notes="oracle match: tests/test_engine.py CASES (2, 0.2)")
    return run


# --------------------------------------------------------------------------- float32 sweep


def _f32_checks(nu):
    def checks(result, s, failures):
        z = s["pressure"]
        th = s["theory"]["pressure"]
        if nu in DENSE_Z_BAND:
            lo, hi = DENSE_Z_BAND[nu]
            ok = lo <= z["mean"] <= hi
            ref = f"band[{lo},{hi}]"
        else:
            ok = abs(z["mean"] - th) <= 4 * _sem(z) + 0.01 * th
            ref = f"kt {th:.4g}"
        if not math.isfinite(z["mean"]) or not ok:
            failures.append(f"Z = {z['mean']:.4g} ({ref})")
        lam = _lambda_kt(nu)
        deficit = 1.0 - float(np.min(result.per_replica["min_separation"]))
        # contacts are resolved to ~ x eps32 with x = min(lambda, L/sqrt 2) the flight
        # length (the discriminant |v|^2 - (r x v)^2 has no r^2-sized cancellation)
        scale = min(lam, result.scene.box_length / math.sqrt(2.0)) * 2.0**-24
        return (f"Z={_fmt(z)} ({ref}); lambda={lam:.3g} d; 1-r_min={deficit:.2g} "
                f"= {deficit / scale:.2g} x min(lambda, L/sqrt2) eps32")
    return checks


def _f32(nu, n, replicas, cpp, equilibrate, label=""):
    def run():
        scene = Scene(n, nu, dtype="float32")
        return _ensemble(f"float32 nu={nu} N={n}{label}", "float32", scene, replicas, cpp,
                         equilibrate, 0, _f32_checks(nu))
    return run


# --------------------------------------------------------------------------- length (full mode)

_LENGTH_OMEGA = {}   # dtype -> (omega, sem) of the long runs, to compare the two clocks


def _length(dtype, collisions):
    def run():
        t0 = time.perf_counter()
        scene = Scene(64, 0.3, dtype=dtype)
        cpp = 2.0 * collisions / scene.n_disks
        failures = []
        result = simulate(scene, replicas=1, collisions_per_particle=cpp, equilibrate=0, seed=0,
                          progress=False)
        s = result.summary()
        pr = result.per_replica
        drift = float(pr["energy_drift"][0])
        mom = float(pr["momentum"][0])
        limit = 1e-10 if dtype == "float64" else 1e-4   # the float32 limit of every other case
        if int(result.status[0]) != Status.OK:
            failures.append(f"status {_status_string(result.status)}")
        if abs(drift) > limit:
            failures.append(f"|energy drift| {abs(drift):.3g} > {limit:g}")
        final = np.asarray(result.final_state.position)
        if not np.all((final >= 0) & (final < scene.box_length)):
            failures.append("positions outside [0, L)")
        chunks = result.per_chunk["pressure"].shape[0]
        total_time = 2.0 * pr["collisions"][0] / (scene.n_disks * pr["collision_frequency"][0]
                                                  * math.sqrt(pr["granular_temperature"][0]))
        eps = float(np.finfo(np.dtype(dtype)).eps)
        events_per_chunk = 1.3 * pr["collisions"][0] / chunks
        # The clock: per chunk the engine sums ~events_per_chunk event intervals in the
        # scene dtype (relative error <= events x eps/2, typically sqrt(events) x eps);
        # the host adds the chunk sums in float64.  Event times are relative to "now" and
        # positions are wrapped into [0, L) after every event, so neither grows with T.
        clock_bound = events_per_chunk * eps / 2
        clock_typical = math.sqrt(events_per_chunk) * eps
        z, omega = s["pressure"], s["collision_frequency"]
        _LENGTH_OMEGA[dtype] = (omega["mean"], _sem(omega))
        clock = ""
        if dtype != "float64" and "float64" in _LENGTH_OMEGA:
            # a biased clock would bias omega = 2 C / (N T): compare with the float64 run
            w64, s64 = _LENGTH_OMEGA["float64"]
            diff = omega["mean"] / w64 - 1.0
            clock = (f"; omega vs float64 run {100 * diff:+.3f} % "
                     f"({diff * w64 / max(math.hypot(_sem(omega), s64), 1e-300):+.1f} sigma)")
        metrics = (f"T={total_time:.6g} d/sqrt(psi) over {chunks} chunks; clock rel. error "
                   f"typ {clock_typical:.1g} (bound {clock_bound:.1g}){clock}; position resolution "
                   f"ulp(L)={np.spacing(np.dtype(dtype).type(scene.box_length)):.2g} d (no growth); "
                   f"Z={_fmt(z, 5)} omega={_fmt(omega, 5)} (block sem)")
        nan_count = _nonfinite(final, result.final_state.velocity)
        return _row(f"length 1e7 collisions, 1 replica ({dtype})", "length", scene, 1,
                    int(pr["collisions"][0]), _status_string(result.status), drift, mom,
                    float(pr["min_separation"][0]), nan_count, math.nan, metrics, failures,
                    time.perf_counter() - t0)
    return run


# --------------------------------------------------------------------------- the case list


def cases() -> list:
    out = []
    # dense: quick at N = 86 (Hunt's densest cell size in the tests), full adds N = 256
    for nu in (0.68, 0.70, 0.72):
        out.append(Case(f"dense-{nu}-86", "dense", _dense(nu, 86, 4, 150, 100)))
    for nu in (0.68, 0.70, 0.72):
        out.append(Case(f"dense-{nu}-256", "dense", _dense(nu, 256, 4, 200, 100), quick=False))
    # dilute: box < lambda, a few lambda, many lambda
    out += [
        Case("dilute-0.001-64", "dilute", _dilute(0.001, 64, 8, 200, 20)),
        Case("dilute-0.001-1024", "dilute", _dilute(0.001, 1024, 2, 8, 4)),
        Case("dilute-0.001-4096", "dilute", _dilute(0.001, 4096, 1, 12, 4), quick=False),
        Case("dilute-0.015-50", "dilute", _dilute(0.015, 50, 8, 400, 20)),
        Case("dilute-0.015-1024", "dilute", _dilute(0.015, 1024, 2, 16, 5)),
        # float64 at L ~ 1400-2800 d (positions resolved to L eps64)
        Case("dilute-0.0001-256", "dilute", _dilute(0.0001, 256, 2, 20, 4), quick=False),
        Case("dilute-0.0001-1024", "dilute", _dilute(0.0001, 1024, 2, 20, 10), quick=False),
    ]
    # thermal stiffness
    out += [
        Case("thermal-float64", "thermal", _thermal("float64", 8, 150)),
        Case("thermal-float32", "thermal", _thermal("float32", 4, 150)),
    ]
    # geometry, both dtypes
    for dtype in ("float64", "float32"):
        for sign, e in ((-1, 3), (-1, 6), (-1, 9), (-1, 12), (1, None), (1, 12)):
            out.append(Case(f"grazing-{sign}-{e}-{dtype}", "geometry", _grazing((sign, e), dtype)))
        out += [
            Case(f"triple-{dtype}", "geometry", _triple_120(dtype)),
            Case(f"cradle-{dtype}", "geometry", _cradle(dtype)),
            Case(f"rest-{dtype}", "geometry", _at_rest(dtype, False)),
            Case(f"rest-moving-{dtype}", "geometry", _at_rest(dtype, True)),
            Case(f"corner-{dtype}", "geometry", _corner(dtype)),
            Case(f"two-disks-{dtype}", "geometry", _two_disks(dtype, 16, 2000)),
        ]
    # float32 across densities (float64 counterparts: the dense and dilute groups)
    for nu, n, r, cpp, eq in ((0.001, 64, 4, 200, 20), (0.001, 256, 4, 20, 5),
                              (0.002, 256, 4, 60, 5), (0.005, 256, 4, 60, 10),
                              (0.015, 1024, 2, 20, 5), (0.0001, 256, 2, 20, 4), (0.1, 64, 4, 400, 20),
                              (0.3, 64, 4, 400, 20), (0.5, 64, 4, 400, 20),
                              (0.68, 86, 4, 150, 100), (0.72, 86, 4, 150, 100)):
        quick = (nu, n) in {(0.001, 256), (0.005, 256), (0.3, 64), (0.72, 86)}
        out.append(Case(f"float32-{nu}-{n}", "float32", _f32(nu, n, r, cpp, eq), quick=quick))
    out += [
        Case("float32-0.3-64-long", "float32", _f32(0.3, 64, 4, 20_000, 20, label=" (6.4e5 collisions/replica)"),
             quick=False),
        Case("length-float64", "length", _length("float64", 10_000_000), quick=False),
        Case("length-float32", "length", _length("float32", 10_000_000), quick=False),
    ]
    return out


def run_cases(selected, log=sys.stderr) -> list:
    rows = []
    for case in selected:
        t0 = time.perf_counter()
        try:
            row = case.run()
        except ValueError as exc:
            # The scene or run is refused before anything compiles (e.g. float32
            # outside its safe range): that is the intended outcome for a case
            # the engine cannot run accurately, so it is reported, not hidden.
            row = {"case": case.name, "group": case.group, "dtype": "", "n": "", "nu": "",
                   "box_length": math.nan, "box_over_lambda": math.nan, "replicas": 0,
                   "collisions_per_replica": 0, "status": "rejected", "energy_drift": math.nan,
                   "momentum": math.nan, "min_separation_deficit": math.nan, "nan_count": 0,
                   "events_per_collision": math.nan, "metrics": "",
                   "verdict": "REJECTED up front", "notes": str(exc),
                   "seconds": time.perf_counter() - t0}
        row["id"] = case.name
        rows.append(row)
        print(f"[{time.perf_counter() - t0:6.1f} s] {row['verdict']:<28s} {row['case']}", file=log,
              flush=True)
    return rows


# --------------------------------------------------------------------------- output


def _g(v, digits=3):
    if isinstance(v, (float, np.floating)):
        if math.isnan(v):
            return "nan"
        return f"{v:.{digits}g}"
    return str(v)


def markdown(rows) -> str:
    head = ["case", "dtype", "N", "nu", "L/lambda", "status", "energy drift", "momentum", "1 - r_min",
            "NaN", "events/coll", "metrics", "verdict", "notes"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["case"], r["dtype"], str(r["n"]), _g(r["nu"]), _g(r["box_over_lambda"]), r["status"],
                 _g(r["energy_drift"], 2), _g(r["momentum"], 2), _g(r["min_separation_deficit"], 2),
                 str(r["nan_count"]), _g(r["events_per_collision"]), r["metrics"], r["verdict"],
                 r["notes"]]
        lines.append("| " + " | ".join(c.replace("|", "/") for c in cells) + " |")
    return "\n".join(lines)


def float32_safe_range(rows) -> str:
    """Summarise the float32 sweep: the worst r_min deficit against lambda."""
    f32 = [r for r in rows if r["dtype"] == "float32" and r["group"] in ("float32", "length")]
    if not f32:
        return ""
    tol = _tol("float32")
    lines = [f"float32 (overlap tolerance {tol:g} d):"]
    for r in sorted(f32, key=lambda r: r["nu"]):
        lam = _lambda_kt(r["nu"])
        per = r["energy_drift"] / r["collisions_per_replica"] if r["collisions_per_replica"] else math.nan
        lines.append(f"  nu = {r['nu']:<6g} N = {r['n']:<5d} lambda = {lam:7.3g} d  L = {r['box_length']:7.4g} d"
                     f"  1 - r_min = {r['min_separation_deficit']:.2g}  |drift| = {r['energy_drift']:.2g}"
                     f" ({per:.2g}/collision over {r['collisions_per_replica']})"
                     f"  status {r['status']:<14s} {r['verdict']}")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description="stability of jaxdem on stiff and extreme cases")
    parser.add_argument("--quick", action="store_true", help="quick cases only (~1 min)")
    parser.add_argument("--out", default="results", help="output directory (default results/)")
    parser.add_argument("--only", default=None, help="run only cases whose id contains this text")
    parser.add_argument("--strict", action="store_true", help="exit 1 if any case fails")
    args = parser.parse_args(argv)
    selected = [c for c in cases() if (c.quick if args.quick else c.full)]
    if args.only:
        selected = [c for c in selected if args.only in c.name or args.only == c.group]
    t0 = time.perf_counter()
    rows = run_cases(selected)
    seconds = time.perf_counter() - t0
    os.makedirs(args.out, exist_ok=True)
    csv_path = os.path.join(args.out, "stability.csv")
    with open(csv_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: (repr(float(v)) if isinstance(v, (float, np.floating)) else v)
                             for k, v in r.items()})
    failed = [r for r in rows if r["verdict"] == "FAIL"]
    from .bench import machine_description

    text = [f"# jaxdem stability ({'quick' if args.quick else 'full'} mode)", "",
            f"{len(rows)} cases in {seconds:.0f} s on {machine_description()}.", "",
            markdown(rows), "", "```", float32_safe_range(rows), "```", ""]
    text.append(f"**{len(failed)} failing case(s)**" + (":" if failed else "."))
    for r in failed:
        text.append(f"- {r['case']} ({r['dtype']}): {r['notes']}")
    md = "\n".join(text) + "\n"
    with open(os.path.join(args.out, "stability.md"), "w") as fh:
        fh.write(md)
    print(md)
    print(f"wrote {csv_path} and stability.md ({seconds:.0f} s)", file=sys.stderr)
    return 1 if (args.strict and failed) else 0


if __name__ == "__main__":
    sys.exit(main())
