"""Heat transfer beyond Hunt's assumptions: the validation study (first model: a
heat-transfer coefficient that depends on the disk's speed).

Public: :func:`speed_h_cell`, :func:`contact_cell`, :func:`main`
(``scripts/heat_transfer_models.py``).

What is checked: with h(C)/h(C_bar) = f(C/C_bar) = (2 + a s^b)/(2 + a) (a Nusselt
correlation, Ranz & Marshall's b = 1/2; a = inf the power law s^b), Hunt's
conductivity ratio k/k_eq16 against the speed-averaged flight-time theory
int x e^{-x}/(1 + BiFo f(2 sqrt(x/pi))) dx (:func:`jaxdem.theory.conductivity_ratio_speed`,
derived there), BiFo taken at the mean speed.  Each flight relaxes at its own
constant rate, so the engine's update stays exact (:mod:`jaxdem.thermal`);
a = 0 is Hunt's model to round-off (tests).

Second model, contact conduction: touching disks exchange (1 - exp(-2 X s^p))/2 of
their temperature difference (s the normal impact speed over its mean; Hertz's
contact time: p = -1/5; :func:`jaxdem.thermal.contact_fraction`).  For disks kept
at the fluid temperature (sigma = 0) all heat goes by contact and
k = nu omega <epsilon>/4 = (2/sqrt(pi)) nu^2 g0 <epsilon> with Enskog's omega
(:func:`jaxdem.theory.conductivity_contact`), compared with the measured collision
frequency omega; at finite BiFo the table gives
the measured k with and without contact (no closed form is claimed there).
Dissipation heating, finite Biot numbers and thermal walls are not implemented yet.
"""

from __future__ import annotations

import math

import numpy as np

from . import theory
from .driver import simulate
from .outputs import pyplot, save_figure, study_arguments, write_study_table
from .scene import Scene
from .stats import against_theory

__all__ = ["speed_h_cell", "main", "COLUMNS", "FORMS"]

COLUMNS = ["a", "b", "bifo", "n", "nu", "replicas", "k_ratio", "k_ratio_sem", "k_ratio_theory",
           "k_ratio_constant_h", "correction", "correction_sem", "correction_theory"]

#: (a, b) of the study: Hunt's constant h, Ranz-Marshall with two convective
#: shares, and h proportional to the speed.
FORMS = ((0.0, 0.5), (1.0, 0.5), (10.0, 0.5), (math.inf, 1.0))


def speed_h_cell(a, b, bifo=(0.1, 0.3, 1.0, 3.0, 10.0), n=64, nu=0.3, replicas=32,
                 collisions=400, seed=0):
    """One run with every BiFo as a channel: rows of measured k/k_eq16 against the theory."""
    scene = Scene(n, nu, bifo=tuple(bifo), nusselt=(a, b))
    summary = simulate(scene, replicas=replicas, collisions_per_particle=collisions, seed=seed,
                       progress=False).summary()
    rows = []
    for entry in summary["conductivity"]:
        th = entry["theory"]
        rows.append({"a": a, "b": b, "bifo": entry["bifo"], "n": n, "nu": nu,
                     "replicas": replicas, "k_ratio": entry["k_ratio"]["mean"],
                     "k_ratio_sem": entry["k_ratio"]["sem"], "k_ratio_theory": th["k_ratio_speed"],
                     "k_ratio_constant_h": th["k_ratio_exponential_flights"]})
    return rows


CONTACT_COLUMNS = ["x", "p", "bifo", "n", "nu", "k", "k_sem", "k_without_contact",
                   "k_without_contact_sem", "k_theory"]


def _contact_run(contact, bifo, n, nu, replicas, collisions, seed):
    scene = Scene(n, nu, bifo=tuple(bifo), sigma=(0.0,), contact_conductance=contact)
    return simulate(scene, replicas=replicas, collisions_per_particle=collisions, seed=seed,
                    progress=False).summary()


def contact_cell(x, p, bifo=(0.3, 1.0, 3.0), n=64, nu=0.3, replicas=32, collisions=400, seed=0,
                 without=None):
    """Conductivity with contact conduction (X, p) against the same run without it, for
    the BiFo channels and an isothermal (sigma = 0) one; ``without``: that run's summary
    when the caller has it already (the same for every (X, p))."""
    settings = (bifo, n, nu, replicas, collisions, seed)
    with_contact = _contact_run((x, p), *settings)
    if without is None:
        without = _contact_run(None, *settings)
    # k = nu omega <epsilon>/4 with the measured collision frequency (Enskog's omega
    # with Henderson's g0 is theory.conductivity_contact)
    omega = with_contact["collision_frequency"]["mean"]
    rows = []
    for a, b in zip(with_contact["conductivity"], without["conductivity"]):
        isothermal = not math.isfinite(a["bifo"])
        rows.append({"x": x, "p": p, "bifo": a["bifo"], "n": n, "nu": nu,
                     "k": a["k_flux"]["mean"], "k_sem": a["k_flux"]["sem"],
                     "k_without_contact": b["k_flux"]["mean"],
                     "k_without_contact_sem": b["k_flux"]["sem"],
                     "k_theory": nu * omega * float(theory.mean_contact_fraction(x, p)) / 4.0
                     if isothermal else math.nan})
    return rows


def _plot(rows, out):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    grid = np.logspace(-1.2, 1.2, 60)
    for a, b in FORMS:
        sel = [r for r in rows if (r["a"], r["b"]) == (a, b)]
        if not sel:
            continue
        label = f"a = {a:g}, b = {b:g}" if math.isfinite(a) else f"h ~ C^{b:g}"
        line = ax.semilogx(grid, np.asarray(theory.conductivity_ratio_speed(grid, a, b)), "-",
                           label=f"theory, {label}")[0]
        ax.errorbar([r["bifo"] for r in sel], [r["k_ratio"] for r in sel],
                    [r["k_ratio_sem"] for r in sel], fmt="o", capsize=3,
                    color=line.get_color(), label=f"jaxdem, {label}")
    ax.set_xlabel("BiFo at the mean speed")
    ax.set_ylabel("k / k_eq16")
    ax.legend(fontsize=7)
    save_figure(fig, out, "heat_transfer_models.png")


def main(argv=None):
    args = study_arguments("heat transfer beyond Hunt: a speed-dependent h", argv)
    forms = FORMS[:2] if args.quick else FORMS
    rows = [r for a, b in forms for r in speed_h_cell(
        a, b, **(dict(bifo=(1.0,), replicas=8, collisions=100) if args.quick else {}))]
    # the speed correction alone: k over the constant-h run's k at the same BiFo (this
    # takes out the constant-h model's own error, which grows below BiFo ~ 0.5)
    base = {r["bifo"]: r for r in rows if r["a"] == 0.0}
    for r in rows:
        b0 = base.get(r["bifo"])
        r["correction"] = r["k_ratio"] / b0["k_ratio"] if b0 else math.nan
        r["correction_sem"] = r["correction"] * math.hypot(
            r["k_ratio_sem"] / r["k_ratio"], b0["k_ratio_sem"] / b0["k_ratio"]) if b0 else math.nan
        r["correction_theory"] = r["k_ratio_theory"] / r["k_ratio_constant_h"]
    lines = ["| a | b | BiFo | k/k_eq16 | speed-averaged theory | diff/sem | constant h, "
             "1/(1 + BiFo) | k/k(a = 0) | theory | diff/sem |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['a']:g} | {r['b']:g} | {r['bifo']:g} | "
                     f"{against_theory(r, 'k_ratio')} | {r['k_ratio_constant_h']:.4f} | "
                     + (f"{against_theory(r, 'correction')} |" if r["a"] != 0.0 else "1 | 1 | |"))
    text = write_study_table(args.out, "heat_transfer_models", rows, COLUMNS, lines)
    _plot(rows, args.out)
    contacts = ((0.5, -0.2),) if args.quick else ((0.1, -0.2), (0.5, -0.2), (math.inf, 0.0))
    size = dict(replicas=8, collisions=100) if args.quick else dict(replicas=32, collisions=400)
    without = _contact_run(None, (0.3, 1.0, 3.0), 64, 0.3, seed=0, **size)
    crows = [r for x, p in contacts for r in contact_cell(x, p, without=without, **size)]
    clines = ["| X | p | BiFo | k with contact | isothermal theory (measured omega) | diff/sem | "
              "k without | ", "|---|---|---|---|---|---|---|"]
    for r in crows:
        iso = math.isfinite(r["k_theory"])
        clines.append(f"| {r['x']:g} | {r['p']:g} | {r['bifo']:g} | "
                      + (against_theory(r, "k") if iso else f"{r['k']:.4f} ± {r['k_sem']:.4f} | | ")
                      + f" | {r['k_without_contact']:.4f} ± {r['k_without_contact_sem']:.4f} |")
    ctext = write_study_table(args.out, "contact_conduction", crows, CONTACT_COLUMNS, clines)
    print(text)
    print(ctext)
    return 0
