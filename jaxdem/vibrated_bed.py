"""A vibrated bed: inelastic disks on a floor y_w = A (1 + sin 2 pi F t) under gravity,
the study behind ``scripts/vibrated_bed.py``.

Public: :func:`vibrated_bed_cell`, :func:`scaling_exponent`, :func:`main`,
``BED_COLUMNS``, ``PROFILE_COLUMNS``.

What is measured and against what (units: lengths in d, g the gravity, so
temperatures in m g d and velocities in sqrt(g d); each replica's own velocity
unit cancels in these ratios):

* **The steady state's momentum balance** (exact on average): the floor's mean
  force per length minus the top wall's is the bed's weight, sigma_b - sigma_t =
  N m g / L; reported as the excess in sems (a check, not a fit).
* **The granular temperature** psi/(g d) (the bed's mean, time averaged) and the
  height of the centre of mass above the floor's mean height A, h_cm/d, against
  the floor's peak speed V = A omega at fixed frequency, and the bed's rise
  h_cm - h_rest over its centre of mass at rest (:func:`rest_height`).  Both grow
  as a power V^alpha: :func:`local_exponents` gives d log / d log V between
  neighbouring speeds with their errors (the table's line; a confined bed bends
  the law), :func:`scaling_exponent` one weighted least-squares line.  For comparison,
  as summed up by Yang & Candela (2000, arXiv cond-mat/0001115) for the rise of
  the centre of mass:
  alpha = 2 in one dimension (a single ball on a fast floor: energy ~ V^2) and
  1.3 - 1.5 in 2D experiments and simulations of inelastic beds (Warr, Huntley &
  Jacques 1995 measured psi ~ V^1.41), their own 3D beds 1.0; the exponent
  depends on the number of layers and on e.  That comparison is of a regime,
  not of numbers: the published beds differ in N, e and Gamma.
* **Profiles** across the channel: solid fraction and granular temperature
  (in m g d) in bins of y.
"""

from __future__ import annotations

import math

import numpy as np

from .driver import simulate
from .outputs import pyplot, save_figure, study_arguments, write_study_table
from .scene import Scene
from .stats import mean_sem

__all__ = ["vibrated_bed_cell", "rest_height", "scaling_exponent", "local_exponents",
           "write_rise_table", "main",
           "BED_COLUMNS", "PROFILE_COLUMNS"]

BED_COLUMNS = ["n", "nu", "e", "wall_e", "amplitude", "frequency", "gravity",
               "peak_speed", "peak_acceleration", "replicas", "collisions", "temperature",
               "temperature_sem", "centre_height", "centre_height_sem", "rest_height",
               "rise", "rise_sem", "power",
               "power_sem", "balance_excess_sem", "status"]
PROFILE_COLUMNS = ["case", "y", "solid_fraction", "solid_fraction_sem", "temperature",
                   "temperature_sem"]


def _mean_sem(values):
    """(mean, sem) over the finite values (:func:`jaxdem.stats.mean_sem`)."""
    m = mean_sem(values)
    return m["mean"], m["sem"]


def rest_height(n_disks, width):
    """Height of the centre of mass (d) of N unit disks at rest in close-packed rows on
    a flat floor of ``width`` (d): rows of floor(width) disks, sqrt(3)/2 apart, the
    first at 1/2 (the reference of the bed's rise)."""
    per_row = int(math.floor(width))
    heights = [0.5 + (k // per_row) * math.sqrt(3.0) / 2.0 for k in range(n_disks)]
    return float(np.mean(heights))


def vibrated_bed_cell(n, nu, amplitude, frequency, gravity=1.0, e=0.9, wall_e=0.9,
                      threshold=0.02, replicas=8, collisions=300, equilibrate=200.0, bins=16,
                      seed=0):
    """One bed: N disks (restitution ``e``, threshold speed ``threshold`` in
    sqrt(psi_0)) on a floor of amplitude A (d) and frequency F (sqrt(psi_0)/d) with
    restitution ``wall_e``, under ``gravity`` (psi_0/d).  Returns (row, profile rows)."""
    scene = Scene(n, nu, walls=f"vibrated:{amplitude}:{frequency}", gravity=gravity,
                  restitution=e, wall_restitution=wall_e, restitution_threshold=threshold,
                  profiles=bins)
    result = simulate(scene, replicas=replicas, collisions_per_particle=collisions,
                      equilibrate=equilibrate, seed=seed, progress=False)
    summary, pr, healthy = result.summary(), result.per_replica, result.healthy
    L = scene.box_length
    g = np.asarray(result.final_state.walls, np.float64)[:, 3]      # each replica's units
    psi = pr["granular_temperature"]
    omega = 2.0 * math.pi * frequency
    y = (np.arange(bins) + 0.5) * L / bins
    density = pr["profile_solid_fraction"]
    centre = density @ y / density.sum(axis=1) - amplitude          # above the floor's mean
    weight = n * g / (L * psi)
    excess = _mean_sem((pr["wall_normal_stress_bottom"] - pr["wall_normal_stress_top"]
                        - weight)[healthy])
    row = {"n": n, "nu": nu, "e": e, "wall_e": wall_e, "amplitude": amplitude,
           "frequency": frequency, "gravity": gravity, "peak_speed": amplitude * omega,
           "peak_acceleration": amplitude * omega ** 2 / gravity, "replicas": replicas,
           "collisions": collisions,
           "balance_excess_sem": excess[0] / excess[1] if excess[1] > 0 else math.nan,
           "status": ",".join(f"{k}:{v}" for k, v in summary["status"].items() if v)}
    # psi in m g d; the floor's power per disk (m psi^{3/2}/d) in m g^{3/2} d^{1/2}
    row["rest_height"] = rest_height(n, L)
    for key, values in (("temperature", psi / g), ("centre_height", centre),
                        ("rise", centre - row["rest_height"]),
                        ("power", pr["wall_power"] * (psi / g) ** 1.5)):
        row[key], row[f"{key}_sem"] = _mean_sem(values[healthy])
    temperature = pr["profile_temperature"][healthy] * (psi / g)[healthy, None]
    rows = []
    for b in range(bins):
        nu_b = _mean_sem(density[healthy, b])
        t_b = _mean_sem(temperature[:, b])
        rows.append({"case": f"V={amplitude * omega:.3g}", "y": float(y[b]),
                     "solid_fraction": nu_b[0], "solid_fraction_sem": nu_b[1],
                     "temperature": t_b[0], "temperature_sem": t_b[1]})
    return row, rows


def scaling_exponent(speeds, values, sems):
    """(alpha, its standard error): the slope of log(values) against log(speeds),
    weighted by 1/sem(log value)^2 = (value/sem)^2."""
    x, y = np.log(np.asarray(speeds, np.float64)), np.log(np.asarray(values, np.float64))
    w = np.asarray(values, np.float64) / np.asarray(sems, np.float64)
    design = np.stack([x, np.ones_like(x)], axis=1) * w[:, None]
    coef, *_ = np.linalg.lstsq(design, y * w, rcond=None)
    covariance = np.linalg.inv(design.T @ design)
    return float(coef[0]), float(math.sqrt(covariance[0, 0]))


def local_exponents(speeds, values, sems):
    """The power law's local exponents between neighbouring speeds,
    d log(value) / d log(V), each with its standard error (the two values'
    independent errors): [(alpha, sem), ...], one fewer than the speeds."""
    out = []
    for (v0, y0, s0), (v1, y1, s1) in zip(zip(speeds, values, sems),
                                          list(zip(speeds, values, sems))[1:]):
        span = math.log(v1 / v0)
        out.append((math.log(y1 / y0) / span, math.hypot(s0 / y0, s1 / y1) / span))
    return out


def write_rise_table(out, beds):
    """``vibrated_bed_rise.csv``: x = V/sqrt(g d), y = the rise (h_cm - h_rest)/d, yerr
    its sem, the input of ``jaxdem fit --model power_law``."""
    import csv
    import os

    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "vibrated_bed_rise.csv"), "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["x", "y", "yerr"])
        for r in beds:
            writer.writerow([r["peak_speed"], r["rise"], r["rise_sem"]])


def _plot(beds, profiles, out):
    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    speed = [r["peak_speed"] for r in beds]
    a.errorbar(speed, [r["temperature"] for r in beds],
               yerr=[r["temperature_sem"] for r in beds], fmt="o-", label="psi/(g d)")
    a.errorbar(speed, [r["rise"] for r in beds],
               yerr=[r["rise_sem"] for r in beds], fmt="s-", label="(h_cm - h_rest)/d")
    a.set_xscale("log"), a.set_yscale("log")
    a.set_xlabel("floor's peak speed V/sqrt(g d)"), a.legend()
    for case in dict.fromkeys(r["case"] for r in profiles):
        rows = [r for r in profiles if r["case"] == case]
        b.plot([r["y"] for r in rows], [r["solid_fraction"] for r in rows], label=case)
    b.set_xlabel("y/d"), b.set_ylabel("solid fraction"), b.legend()
    save_figure(fig, out, "vibrated_bed.png")


def main(argv=None):
    args = study_arguments("a vibrated bed: temperature, height and profiles against the "
                           "floor's speed", argv)
    if args.quick:
        plan = [dict(n=40, nu=0.1, amplitude=a, frequency=0.5, replicas=8, collisions=20,
                     equilibrate=10.0, bins=8) for a in (0.4, 0.5, 0.6)]
    else:
        plan = [dict(n=64, nu=0.1, amplitude=v / (2.0 * math.pi), frequency=1.0, replicas=16,
                     collisions=600, equilibrate=300.0, bins=32)
                for v in (0.7, 1.0, 1.4, 2.0, 2.8)]
    beds, profiles = [], []
    for p in plan:
        row, rows = vibrated_bed_cell(**p)
        beds.append(row)
        profiles += rows
    speeds = [r["peak_speed"] for r in beds]
    local = {key: local_exponents(speeds, [r[key] for r in beds],
                                  [r[f"{key}_sem"] for r in beds])
             for key in ("temperature", "rise")}
    pm = lambda key, f=".4g", e=".2g": lambda r: f"{r[key]:{f}} ± {r[key + '_sem']:{e}}"
    value = lambda key, f="": lambda r: f"{r[key]:{f}}"
    columns = [("N", value("n")), ("nu", value("nu")), ("e = e_w", value("e")),
               ("A/d", value("amplitude", ".4g")), ("V/sqrt(gd)", value("peak_speed", ".3g")),
               ("Gamma", value("peak_acceleration", ".3g")),
               ("psi/(g d)", pm("temperature")), ("h_cm/d", pm("centre_height")),
               ("rise (h_cm - h_rest)/d", pm("rise")),
               ("floor power per disk", pm("power")),
               ("(sigma_b - sigma_t - weight)/sem", value("balance_excess_sem", "+.1f")),
               ("status", value("status"))]
    lines = ["## A vibrated bed (floor y = A(1 + sin 2 pi F t), gravity g)", "",
             "| " + " | ".join(h for h, _ in columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(f(r) for _, f in columns) + " |" for r in beds]
    show = lambda pairs: ", ".join(f"{a:.2f} ± {e:.2g}" for a, e in pairs)
    lines += ["", f"h_rest = {beds[0]['rest_height']:.3f} d (close-packed rows at rest). "
              f"Local exponents d log / d log V between neighbouring speeds: psi, "
              f"{show(local['temperature'])}; the rise, {show(local['rise'])} (published "
              f"for the rise: 2 in 1D, 1.3 - 1.5 in 2D inelastic beds)."]
    text = write_study_table(args.out, "vibrated_bed", beds, BED_COLUMNS, lines)
    write_rise_table(args.out, beds)
    write_study_table(args.out, "vibrated_bed_profiles", profiles, PROFILE_COLUMNS, lines)
    _plot(beds, profiles, args.out)
    print(text)
    return 0
