"""Simple shear flow (Lees-Edwards): the steady state of inelastic disks and the NEMD
viscosity of elastic ones, the study behind ``scripts/shear_flow.py``.

Public: :func:`steady_cell`, :func:`nemd_cell`, :func:`tensor_cell`, :func:`size_cell`,
:func:`main`.

What is measured and against what:

* **Inelastic steady shear** (no thermostat: shear heating balances the
  collisions' loss): psi/(gamma d)^2, the reduced shear rate gamma d/sqrt(psi),
  the stress components P_xx, P_yy, P_xy (kinetic + collisional, peculiar
  velocities) and eta = -P_xy/gamma, against ``nu`` at fixed e and against e at
  fixed nu.  The reference is the elastic-transport closure
  (:func:`jaxdem.theory.steady_shear_temperature`), exact as e -> 1; the
  departures at smaller e (shear thinning, normal stress differences) are what
  the study measures, and ``jaxdem fit shear_temperature`` fits them.  Beside it
  (``*_gaussian`` columns, :func:`gaussian_steady_state`) the Enskog theory of a
  sheared Maxwellian (:func:`jaxdem.theory.enskog_steady_shear`), which carries
  them with no free parameter.  Each run starts at the closure's gamma so that the
  transient is short.
* **NEMD viscosity** of elastic disks held at their psi by the isokinetic
  thermostat, against gamma d/sqrt(psi), beside the equilibrium
  Einstein-Helfand value of the same N and nu (:mod:`jaxdem.gas_transport`):
  the two must agree as gamma -> 0 (the Green-Kubo check of the issue).  2D
  long-time tails make both depend on N (ln N): N is reported with them.

* **Transport tensors of the sheared gas** (:func:`tensor_cell`): in the same
  inelastic steady states, the self-diffusion tensor D_xx, D_yy, D_xy from the
  non-affine MSD, and Hunt's conductivity tensor k_xx, k_yy, k_xy, k_yx
  (``gradient_axis="both"``: the fluid's gradient along y and along x, the fluid
  moving with the mean flow, :mod:`jaxdem.thermal`) against BiFo, beside the gas
  at rest's eq. 15.  Shear makes both anisotropic: largest along the flow, with
  negative off-diagonal parts (Campbell 1997; Savage & Dai 1993).  Beside D, the
  kinetic temperatures t_ab = <c_a c_b> (the kinetic stress over n) and the
  relaxation model's D_xx and D_xy (:func:`jaxdem.theory.sheared_self_diffusion`,
  zeta = t_yy / D_yy fixed by the measured D_yy), replica by replica; and
  (:func:`diffusion_fits`) the CSVs for ``jaxdem fit --model
  sheared_diffusion_xx|xy``, which fit the model's streaming coupling scaled by
  c(nu), with the fits themselves; and the same D against the Enskog theory of a
  sheared Maxwellian (:func:`jaxdem.theory.enskog_sheared_diffusion`), with no free
  parameter and with its rate tensor scaled to the measured D_yy.

* **Steady shear against box size** (:func:`size_cell`, N = 256 ... 16 384, the
  large boxes on the cells that move with the flow): psi/(gamma d)^2 and eta
  beside the homogeneous theory, and whether the uniform shear flow stays
  uniform: the density index (variance over mean of bin counts) and the band
  factor (S(k) of the density modes along the gradient, the ones the sliding
  images leave periodic), each against the homogeneous fluid's S(0) from the
  equation of state (:func:`homogeneous_density_index`).  Uniform shear flow of
  inelastic disks is linearly unstable at long wavelengths (Savage 1992; Tan &
  Goldhirsch 1997; Garzo 2006): large boxes cluster.

``--only steady|tensors|sizes`` runs a part of the study alone (``steady``: the
steady states and the NEMD viscosity, which share a table).
"""

from __future__ import annotations

import math

import numpy as np

from . import fit, theory
from .driver import batched, event_budget, resolve_devices, simulate
from .engine import Status, run_chunk
from .gas_transport import transport_cell
from .outputs import pyplot, save_figure, study_arguments, write_csv, write_study_table
from .scene import Scene
from .stats import mean_sem

__all__ = ["steady_cell", "nemd_cell", "tensor_cell", "size_cell", "diffusion_model",
           "diffusion_fits", "gaussian_steady_state", "temperature_fits", "density_index",
           "band_factor", "homogeneous_density_index", "DENSITY_BIN",
           "TEMPERATURE_FIT_COLUMNS", "main", "STEADY_COLUMNS", "NEMD_COLUMNS",
           "TENSOR_COLUMNS", "SIZE_COLUMNS", "FIT_COLUMNS", "PARTS"]

STEADY_COLUMNS = ["n", "nu", "e", "replicas", "collisions", "temperature_ratio",
                  "temperature_ratio_sem", "temperature_ratio_theory", "shear_rate",
                  "shear_rate_sem", "viscosity", "viscosity_sem", "viscosity_enskog", "p_xx",
                  "p_xx_sem", "p_yy", "p_yy_sem", "p_xy", "p_xy_sem", "n1", "n1_sem", "status",
                  "temperature_ratio_gaussian", "shear_rate_gaussian", "viscosity_gaussian",
                  "p_xx_gaussian", "p_yy_gaussian", "p_xy_gaussian", "n1_gaussian"]
NEMD_COLUMNS = ["n", "nu", "shear_rate", "shear_rate_sem", "replicas", "collisions",
                "viscosity", "viscosity_sem", "viscosity_helfand", "viscosity_helfand_sem",
                "viscosity_enskog", "temperature", "status"]

TENSOR_COLUMNS = ["n", "nu", "e", "bifo", "replicas", "collisions", "shear_rate", "shear_rate_sem",
                  "d_xx", "d_xx_sem", "d_yy", "d_yy_sem", "d_xy", "d_xy_sem", "d_enskog",
                  "k_xx", "k_xx_sem", "k_yy", "k_yy_sem", "k_xy", "k_xy_sem", "k_yx", "k_yx_sem",
                  "k_eq15", "status", "t_xx", "t_xx_sem", "t_yy", "t_yy_sem", "t_xy", "t_xy_sem",
                  "zeta", "zeta_sem", "d_xx_model", "d_xx_model_sem", "d_xy_model",
                  "d_xy_model_sem", "d_xx_gap", "d_xx_gap_sem", "d_xy_gap", "d_xy_gap_sem",
                  "t_xx_gaussian", "t_yy_gaussian", "t_xy_gaussian",
                  "d_xx_gaussian", "d_xx_gaussian_sem", "d_yy_gaussian", "d_yy_gaussian_sem",
                  "d_xy_gaussian", "d_xy_gaussian_sem", "gaussian_scale", "gaussian_scale_sem",
                  "d_xx_gaussian_scaled", "d_xx_gaussian_scaled_sem", "d_xy_gaussian_scaled",
                  "d_xy_gaussian_scaled_sem", "d_xx_gaussian_gap", "d_xx_gaussian_gap_sem",
                  "d_xy_gaussian_gap", "d_xy_gaussian_gap_sem"]
SIZE_COLUMNS = ["n", "nu", "e", "replicas", "collisions", "box_length", "neighbours",
                "temperature_ratio", "temperature_ratio_sem", "temperature_ratio_gaussian",
                "shear_rate", "shear_rate_sem", "viscosity", "viscosity_sem", "n1", "n1_sem",
                "density_bins", "density_index", "density_index_sem", "band_factor",
                "band_factor_sem", "homogeneous_s0", "status"]
#: The study's parts (``--only``): the steady states with the NEMD viscosity (one
#: table, shear_flow.{csv,md,png} and shear_flow_nemd.csv), the tensors, and the
#: steady states against box size (shear_flow_sizes.{csv,md}, shear_clustering.png).
PARTS = ("steady", "tensors", "sizes")


def _status(summary):
    return ",".join(f"{k}:{v}" for k, v in summary["status"].items() if v)


def steady_cell(n, nu, e, replicas=16, collisions=300, equilibrate=60.0, seed=0):
    """One inelastic steady-shear run started at the closure's shear rate."""
    start = 1.0 / math.sqrt(float(theory.steady_shear_temperature(nu, e)))
    scene = Scene(n, nu, restitution=e, shear_rate=start)
    summary = simulate(scene, replicas=replicas, collisions_per_particle=collisions,
                       equilibrate=equilibrate, seed=seed, progress=False).summary()
    shear, stress = summary["shear"], summary["stress"]
    row = {"n": n, "nu": nu, "e": e, "replicas": replicas, "collisions": collisions,
           "temperature_ratio_theory": shear["theory"]["temperature_ratio"],
           "viscosity_enskog": shear["theory"]["viscosity_enskog"], "status": _status(summary)}
    for key, value in (("temperature_ratio", shear["temperature_ratio"]),
                       ("shear_rate", shear["shear_rate"]), ("viscosity", summary["viscosity"]),
                       ("p_xx", stress["xx"]), ("p_yy", stress["yy"]), ("p_xy", stress["xy"]),
                       ("n1", stress["n1"])):
        row[key], row[f"{key}_sem"] = value["mean"], value["sem"]
    return dict(row, **gaussian_steady_state(nu, e))


def density_index(positions, box_length, bins):
    """Variance over mean of the disk counts in ``bins`` x ``bins`` square bins of the
    cell, per replica ((R, N, 2) positions in [0, L)).  For a homogeneous fluid and
    bins much wider than its correlation length this is the structure factor
    S(0) (:func:`homogeneous_density_index`); clusters raise it far above."""
    pos = np.asarray(positions, np.float64)
    cell = np.clip(np.floor(pos / box_length * bins).astype(int), 0, bins - 1)
    flat = cell[..., 1] * bins + cell[..., 0]
    counts = np.stack([np.bincount(f, minlength=bins * bins) for f in flat.reshape(
        -1, flat.shape[-1])]).reshape(flat.shape[:-1] + (bins * bins,))
    return np.var(counts, axis=-1) / np.mean(counts, axis=-1)


def band_factor(positions, box_length, modes=3):
    """S(k) = |sum_j exp(i k y_j)|^2 / N at k = 2 pi m / L along y (the velocity
    gradient), averaged over m = 1 .. ``modes``, per replica: the density modes that
    the Lees-Edwards images leave periodic (they do not depend on x).  ~S(0) in a
    homogeneous fluid; bands along the flow raise it."""
    y = np.asarray(positions, np.float64)[..., 1]
    k = 2.0 * math.pi * np.arange(1, modes + 1) / box_length
    amplitude = np.abs(np.sum(np.exp(1j * k[:, None, None] * y[None]), axis=-1)) ** 2
    return np.mean(amplitude, axis=0) / y.shape[-1]


def homogeneous_density_index(nu) -> float:
    """S(0) = [d(nu Z)/d nu]^-1 of hard disks in equilibrium (Henderson's Z, the
    compressibility route; m = d = 1): what :func:`density_index` and
    :func:`band_factor` give in a homogeneous fluid (0.258 at nu = 0.3)."""
    import jax

    pressure = lambda v: v * theory.compressibility_factor(v)
    return 1.0 / float(jax.grad(pressure)(float(nu)))


def gaussian_steady_state(nu, e) -> dict:
    """The Enskog theory of steady shear with a sheared Maxwellian
    (:func:`jaxdem.theory.enskog_steady_shear`) as the study's ``*_gaussian`` columns
    (stresses in m psi/d^2, eta in m sqrt(psi)/d, the kinetic temperatures in psi)."""
    state = theory.enskog_steady_shear(nu, e).as_dict()
    row = {f"{k}_gaussian": state[k] for k in ("temperature_ratio", "shear_rate", "viscosity",
                                                "n1")}
    row.update({f"p_{c}_gaussian": v for c, v in state["stress"].items()})
    row.update({f"t_{c}_gaussian": v for c, v in state["kinetic_temperature"].items()})
    return row


def nemd_cell(n, nu, gamma, replicas=16, collisions=300, equilibrate=20.0, seed=0):
    """One thermostatted elastic run at gamma d/sqrt(psi) = ``gamma``."""
    scene = Scene(n, nu, shear_rate=gamma, thermostat="isokinetic")
    summary = simulate(scene, replicas=replicas, collisions_per_particle=collisions,
                       equilibrate=equilibrate, seed=seed, progress=False).summary()
    return {"n": n, "nu": nu, "shear_rate": summary["shear"]["shear_rate"]["mean"],
            "shear_rate_sem": summary["shear"]["shear_rate"]["sem"], "replicas": replicas,
            "collisions": collisions, "viscosity": summary["viscosity"]["mean"],
            "viscosity_sem": summary["viscosity"]["sem"],
            "viscosity_enskog": summary["shear"]["theory"]["viscosity_enskog"],
            "temperature": summary["granular_temperature"]["mean"], "status": _status(summary)}


#: Width of :func:`size_cell`'s density bins (d): wide against the fluid's
#: correlation length (a few d), narrow against the clusters of a large box.
DENSITY_BIN = 12.0


def size_cell(n, nu, e, replicas, collisions, equilibrate=60.0, snapshots=8, spacing=4.0,
              seed=0):
    """One inelastic steady-shear state at box size N: the steady row of
    :func:`steady_cell` (psi/(gamma d)^2, eta, ...; ``neighbours="auto"``, so the
    moving strips of cells from N = 2048 on) and its density structure, taken
    ``snapshots`` times ``spacing`` collisions per particle apart after the
    measurement (chunks of the public engine from the run's final state):
    :func:`density_index` in bins of about :data:`DENSITY_BIN` and
    :func:`band_factor`, each averaged per replica over the snapshots, then over the
    healthy replicas (mean, sem), beside the homogeneous fluid's S(0).  Returns
    (row, the last snapshot's positions of replica 0)."""
    start = 1.0 / math.sqrt(float(theory.steady_shear_temperature(nu, e)))
    scene = Scene(n, nu, restitution=e, shear_rate=start)
    result = simulate(scene, replicas=replicas, collisions_per_particle=collisions,
                      equilibrate=equilibrate, seed=seed, progress=False)
    summary = result.summary()
    shear = summary["shear"]
    length = scene.box_length
    bins = max(2, int(length // DENSITY_BIN))
    step = int(round(spacing * n / 2.0))
    chunk = batched(run_chunk(scene), resolve_devices(None, replicas))   # as simulate splits
    state = result.final_state
    healthy = np.asarray(result.healthy, bool)
    index, band = [], []
    for _ in range(snapshots):
        state, _ = chunk(state, np.int32(step), np.int32(event_budget(step, scene)))
        healthy &= np.asarray(state.status) == Status.OK
        positions = np.asarray(state.position)
        index.append(density_index(positions, length, bins))
        band.append(band_factor(positions, length))
    index = mean_sem(np.mean(index, axis=0), healthy)
    band = mean_sem(np.mean(band, axis=0), healthy)
    row = {"n": n, "nu": nu, "e": e, "replicas": replicas, "collisions": collisions,
           "box_length": length, "neighbours": "cells" if scene.cells else "all-pairs",
           "temperature_ratio_gaussian": gaussian_steady_state(nu, e)[
               "temperature_ratio_gaussian"],
           "density_bins": bins, "density_index": index["mean"],
           "density_index_sem": index["sem"], "band_factor": band["mean"],
           "band_factor_sem": band["sem"], "homogeneous_s0": homogeneous_density_index(nu),
           "status": _status(summary) if healthy.all() else "flagged after the run"}
    for key, value in (("temperature_ratio", shear["temperature_ratio"]),
                       ("shear_rate", shear["shear_rate"]), ("viscosity", summary["viscosity"]),
                       ("n1", summary["stress"]["n1"])):
        row[key], row[f"{key}_sem"] = value["mean"], value["sem"]
    return row, np.asarray(state.position)[0]


def tensor_cell(n, nu, e, bifos=(0.01, 0.1, 1.0, 10.0), replicas=16, collisions=300,
                equilibrate=60.0, seed=0, lags=321):
    """D and k tensors of one inelastic steady shear state: one run carries the MSD and
    every BiFo channel along both axes (the thermal state is passive).  One row per BiFo;
    the D columns repeat on each.  D in d sqrt(psi), k in rho c d sqrt(psi).  ``lags``:
    the MSD's lag grid, t_c/8 apart; the default 321 fits D over 10-40 t_c as the
    scenes at rest do (81 lags, 2.5-10 t_c, gave D 18 % low at nu = 0.5, where the
    sheared MSD is not yet linear)."""
    start = 1.0 / math.sqrt(float(theory.steady_shear_temperature(nu, e)))
    scene = Scene(n, nu, restitution=e, shear_rate=start, diffusion=True, diffusion_lags=lags,
                  bifo=tuple(bifos), gradient_axis="both")
    result = simulate(scene, replicas=replicas, collisions_per_particle=collisions,
                      equilibrate=equilibrate, seed=seed, progress=False)
    summary = result.summary()
    d, shear = summary["diffusion"], summary["shear"]
    gaussian = gaussian_steady_state(nu, e)
    base = {"n": n, "nu": nu, "e": e, "replicas": replicas, "collisions": collisions,
            "shear_rate": shear["shear_rate"]["mean"], "shear_rate_sem": shear["shear_rate"]["sem"],
            "d_enskog": d["theory"], "status": _status(summary),
            **{k: gaussian[k] for k in ("t_xx_gaussian", "t_yy_gaussian", "t_xy_gaussian")}}
    for name in ("xx", "yy", "xy"):
        base[f"d_{name}"], base[f"d_{name}_sem"] = d[name]["mean"], d[name]["sem"]
    for name, q in diffusion_model(result).items():
        base[name], base[f"{name}_sem"] = q["mean"], q["sem"]
    entries = summary["conductivity"]
    along_y = [c for c in entries if c["axis"] == "y"]
    along_x = [c for c in entries if c["axis"] == "x"]
    rows = []
    for y_entry, x_entry in zip(along_y, along_x):
        row = dict(base, bifo=y_entry["bifo"], k_eq15=y_entry["theory"]["k_eq15"])
        for name, entry in (("yy", y_entry), ("xy", y_entry), ("xx", x_entry), ("yx", x_entry)):
            k = entry["components"][name]
            row[f"k_{name}"], row[f"k_{name}_sem"] = k["mean"], k["sem"]
        rows.append(row)
    return rows


def diffusion_model(result) -> dict:
    """The relaxation model of the D tensor (:func:`jaxdem.theory.sheared_self_diffusion`)
    against a sheared run's own D, replica by replica: the kinetic temperatures
    t_ab = <c_a c_b> (the kinetic stress over n = 4 nu / pi, in psi), zeta =
    t_yy / D_yy (sqrt(psi)/d), and the model's D_xx and D_xy at the replica's
    gamma d/sqrt(psi) (d sqrt(psi)), and the gaps D - model of each replica (their sem
    holds the correlation of D with its own prediction); beside it the Enskog theory of a
    sheared Maxwellian (:func:`jaxdem.theory.enskog_sheared_diffusion`) at the replica's
    t_ab and gamma: with no free parameter (``d_*_gaussian``), and with its rate tensor
    scaled by the c that gives the measured D_yy (``gaussian_scale``,
    :func:`jaxdem.theory.enskog_relaxation_scale`; ``d_*_gaussian_scaled`` and the gaps);
    each ``{mean, sem, n}`` over healthy replicas."""
    pr, scene = result.per_replica, result.scene
    density = 4.0 * scene.solid_fraction / math.pi
    t_xx = pr["kinetic_stress_xx"] / density
    t_yy = pr["kinetic_stress_yy"] / density
    t_xy = 0.5 * (pr["kinetic_stress_xy"] + pr["kinetic_stress_yx"]) / density
    zeta = t_yy / pr["D_yy"]
    gamma = pr["shear_rate"]
    d_xx, _, d_xy = (np.asarray(q) for q in theory.sheared_self_diffusion(
        t_xx, t_yy, t_xy, gamma, zeta))
    nu, e = scene.solid_fraction, scene.restitution
    kinetic = (t_xx, t_yy, t_xy, gamma, nu, e)
    g_xx, g_yy, g_xy = (np.asarray(q) for q in theory.enskog_sheared_diffusion(*kinetic))
    scale = np.asarray(theory.enskog_relaxation_scale(pr["D_yy"], *kinetic))
    s_xx, _, s_xy = (np.asarray(q) for q in theory.enskog_sheared_diffusion(
        *kinetic, relaxation_scale=scale))
    values = {"t_xx": t_xx, "t_yy": t_yy, "t_xy": t_xy, "zeta": zeta, "d_xx_model": d_xx,
              "d_xy_model": d_xy, "d_xx_gap": pr["D_xx"] - d_xx, "d_xy_gap": pr["D_xy"] - d_xy,
              "d_xx_gaussian": g_xx, "d_yy_gaussian": g_yy, "d_xy_gaussian": g_xy,
              "gaussian_scale": scale, "d_xx_gaussian_scaled": s_xx,
              "d_xy_gaussian_scaled": s_xy, "d_xx_gaussian_gap": pr["D_xx"] - s_xx,
              "d_xy_gaussian_gap": pr["D_xy"] - s_xy}
    return {name: mean_sem(v, result.healthy) for name, v in values.items()}


#: Columns of the CSV ``jaxdem fit --model shear_temperature|shear_temperature_gaussian``
#: reads (x = e at one nu, y = psi/(gamma d)^2, yerr its sem over replicas).
TEMPERATURE_FIT_COLUMNS = ["x", "y", "yerr", "nu"]


def temperature_fits(out, steady) -> list:
    """``shear_flow_fit_temperature.csv``: psi/(gamma d)^2 against e of the steady
    states at the solid fraction with the most restitutions (x = e, y, yerr, nu), and,
    given more of them than parameters, the fits of the closure's correction
    (``shear_temperature``) and of the Enskog theory's (``shear_temperature_gaussian``)
    to them: the Markdown lines of their table."""
    by_nu = {}
    for r in steady:
        by_nu.setdefault(r["nu"], []).append(r)
    rows = sorted(max(by_nu.values(), key=len), key=lambda r: r["e"])
    data = [{"x": r["e"], "y": r["temperature_ratio"], "yerr": r["temperature_ratio_sem"],
             "nu": r["nu"]} for r in rows]
    write_csv(out, "shear_flow_fit_temperature.csv", data, TEMPERATURE_FIT_COLUMNS)
    lines = [f"## psi/(gamma d)^2 against e at nu = {rows[0]['nu']}: correction factors", "",
             "`jaxdem fit --model shear_temperature_gaussian --input "
             "shear_flow_fit_temperature.csv`", "",
             "| model | parameters | chi2/dof |", "|---|---|---|"]
    col = lambda k: np.array([d[k] for d in data], np.float64)  # noqa: E731
    fitted = False
    for name in ("shear_temperature", "shear_temperature_gaussian"):
        model = fit.get_model(name)
        if len(data) <= len(model.param_names):
            continue
        result = fit.fit(model, col("x"), col("y"), col("yerr"), col("nu"))
        params = ", ".join(f"{n} = {p:.3f} ± {e:.2g}" for n, p, e in
                           zip(model.param_names, result.params, result.sem))
        lines.append(f"| {name} | {params} | {result.chi2:.1f}/{result.dof} |")
        fitted = True
    return lines if fitted else []


#: Columns of the CSVs ``jaxdem fit --model sheared_diffusion_xx|xy`` reads.
FIT_COLUMNS = ["x", "y", "yerr", "nu", "t_xx", "t_yy", "t_xy", "zeta", "e"]


def diffusion_fits(out, states) -> list:
    """``shear_flow_fit_d_xx.csv``, ``_d_yy.csv`` and ``_d_xy.csv`` (one row per state:
    x = gamma d/sqrt(psi), y = D, yerr = its sem over replicas, and nu, the kinetic
    temperatures, zeta and e that the models read, taken as exact), and, given more
    states than parameters, the fits (:mod:`jaxdem.fit`) of the relaxation model's
    coupling (``sheared_diffusion_xx``, ``_xy``) and of the Enskog rate tensor's factor
    (``sheared_diffusion_gaussian_xx``, ``_yy``, ``_xy``) to them: the Markdown lines of
    their table."""
    lines = ["## Correction factors fitted: c(nu) = c0 + c1 nu + c2 nu^2", "",
             "relaxation: the relaxation model with its coupling term scaled by c (c = 1: the "
             "model, c = 0: D = T/zeta); Enskog-Gaussian: the Enskog rate tensor N scaled by c "
             "(c = 1: the theory). Columns taken as exact, yerr the sem of D "
             "(`jaxdem fit --model sheared_diffusion_gaussian_yy --input "
             "shear_flow_fit_d_yy.csv`).", "",
             "| model | D | c0 | c1 | c2 | c at nu = 0.1, 0.3, 0.5 | chi2/dof |",
             "|---|---|---|---|---|---|---|"]
    fitted = False
    for component in ("xx", "yy", "xy"):
        rows = [{"x": r["shear_rate"], "y": r[f"d_{component}"], "yerr": r[f"d_{component}_sem"],
                 **{k: r[k] for k in FIT_COLUMNS[3:]}} for r in states]
        write_csv(out, f"shear_flow_fit_d_{component}.csv", rows, FIT_COLUMNS)
        col = lambda k: np.array([r[k] for r in rows], np.float64)  # noqa: E731
        for label, name in (("relaxation", f"sheared_diffusion_{component}"),
                            ("Enskog-Gaussian", f"sheared_diffusion_gaussian_{component}")):
            if name not in fit.MODELS:
                continue                        # the relaxation model has no D_yy of its own
            model = fit.get_model(name)
            if len(rows) <= len(model.param_names):
                continue
            result = fit.fit(model, col("x"), col("y"), col("yerr"), col("nu"),
                             columns={k: col(k) for k in model.columns})
            p, e = result.params, result.sem
            c_at = ", ".join(f"{p[0] + p[1] * nu + p[2] * nu * nu:.2f}" for nu in (0.1, 0.3, 0.5))
            lines.append(f"| {label} | D_{component} | {p[0]:.3f} ± {e[0]:.2g} | "
                         f"{p[1]:.3f} ± {e[1]:.2g} | {p[2]:.3f} ± {e[2]:.2g} | {c_at} | "
                         f"{result.chi2:.2f}/{result.dof} |")
            fitted = True
    return lines if fitted else []


def _errorbars(ax, x, rows, series, scale=None):
    """One errorbar line per (key, label, sign) of ``series``: sign x rows[key] against
    ``x``, with rows[key_sem]; each divided by rows[scale] when given."""
    for key, label, sign in series:
        div = [r[scale] if scale else 1.0 for r in rows]
        ax.errorbar(x, [sign * r[key] / d for r, d in zip(rows, div)],
                    [r[f"{key}_sem"] / d for r, d in zip(rows, div)], fmt="o-", capsize=3,
                    label=label)


def _plot_tensors(rows, out):
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    ax = axes[0]
    states = sorted({(r["nu"], r["e"]) for r in rows})
    first = [next(r for r in rows if (r["nu"], r["e"]) == s) for s in states]
    nus = [r["nu"] for r in first]
    _errorbars(ax, nus, first, (("d_xx", "D_xx", 1.0), ("d_yy", "D_yy", 1.0),
                                ("d_xy", "-D_xy", -1.0)))
    ax.plot(nus, [r["d_enskog"] for r in first], "k--", lw=0.8, label="Enskog at rest (eq. 17)")
    ax.set_yscale("log")
    ax.set_xlabel("nu")
    ax.set_ylabel("D (d sqrt(psi))")
    ax.set_title(f"self-diffusion under steady shear, e = {first[0]['e']}")
    ax.legend(fontsize=7)
    ax = axes[1]
    nu = min(nus, key=lambda v: abs(v - 0.3))
    sel = sorted((r for r in rows if r["nu"] == nu), key=lambda r: r["bifo"])
    bifo = [r["bifo"] for r in sel]
    _errorbars(ax, bifo, sel, (("k_xx", "k_xx", 1.0), ("k_yy", "k_yy", 1.0),
                               ("k_xy", "-k_xy", -1.0), ("k_yx", "-k_yx", -1.0)), "k_eq15")
    ax.axhline(1.0, color="k", lw=0.8, label="gas at rest, eq. 15")
    ax.set_xscale("log")
    ax.set_xlabel("BiFo")
    ax.set_ylabel("k / k_eq15 (at rest)")
    ax.set_title(f"conductivity tensor under shear, nu = {nu}, e = {sel[0]['e']}")
    ax.legend(fontsize=7)
    save_figure(fig, out, "shear_flow_tensors.png")


def _plot(steady, nemd, out):
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    fixed_e = [r for r in steady if r["e"] == steady[0]["e"]]
    fixed_e.sort(key=lambda r: r["nu"])
    nus = [r["nu"] for r in fixed_e]
    ax = axes[0]
    _errorbars(ax, nus, fixed_e, (("p_xx", "P_xx", 1.0), ("p_yy", "P_yy", 1.0),
                                  ("p_xy", "-P_xy", -1.0)))
    ax.set_yscale("log")
    ax.set_xlabel("nu")
    ax.set_ylabel("stress (m psi/d^2)")
    ax.set_title(f"steady shear, e = {fixed_e[0]['e']}")
    ax.legend(fontsize=7)
    ax = axes[1]
    for group in sorted({r["e"] for r in steady}):
        sel = sorted((r for r in steady if r["e"] == group), key=lambda r: r["nu"])
        if len(sel) < 2:
            continue
        ax.errorbar([r["nu"] for r in sel], [r["temperature_ratio"] for r in sel],
                    [r["temperature_ratio_sem"] for r in sel], fmt="o", capsize=3,
                    label=f"jaxdem, e = {group}")
        ax.plot([r["nu"] for r in sel], [r["temperature_ratio_theory"] for r in sel], "k--",
                lw=0.8, label="closure (Enskog eta, Haff loss)")
        ax.plot([r["nu"] for r in sel], [r["temperature_ratio_gaussian"] for r in sel], "k:",
                lw=1.0, label="Enskog, sheared Maxwellian")
    fixed_nu = sorted((r for r in steady if r["nu"] == steady[-1]["nu"]), key=lambda r: r["e"])
    ax.set_yscale("log")
    ax.set_xlabel("nu")
    ax.set_ylabel("psi / (gamma d)^2")
    ax.legend(fontsize=7)
    ax = axes[2]
    if nemd:
        ax.errorbar([r["shear_rate"] for r in nemd], [r["viscosity"] for r in nemd],
                    [r["viscosity_sem"] for r in nemd], fmt="o-", capsize=3,
                    label=f"NEMD, elastic, isokinetic (N = {nemd[0]['n']}, nu = {nemd[0]['nu']})")
        h, hs = nemd[0]["viscosity_helfand"], nemd[0]["viscosity_helfand_sem"]
        ax.axhspan(h - hs, h + hs, color="C1", alpha=0.3, label="Einstein-Helfand (equilibrium)")
        ax.axhline(nemd[0]["viscosity_enskog"], color="k", lw=0.8, label="Enskog (Gass 1971)")
    if len(fixed_nu) > 1:
        ax.errorbar([r["shear_rate"] for r in fixed_nu], [r["viscosity"] for r in fixed_nu],
                    [r["viscosity_sem"] for r in fixed_nu], fmt="s", capsize=3,
                    label=f"inelastic steady states, nu = {fixed_nu[0]['nu']}")
    ax.set_xlabel("gamma d / sqrt(psi)")
    ax.set_ylabel("eta (m sqrt(psi)/d)")
    ax.legend(fontsize=7)
    save_figure(fig, out, "shear_flow.png")


def main(argv=None):
    args = study_arguments("simple shear: steady inelastic states and NEMD viscosity", argv,
                           parts=PARTS)
    if args.quick:
        steady_plan = [dict(n=64, nu=0.3, e=0.9, replicas=4, collisions=40, equilibrate=20.0),
                       dict(n=64, nu=0.1, e=0.9, replicas=4, collisions=40, equilibrate=20.0)]
        nemd_plan = [dict(n=64, nu=0.3, gamma=0.4, replicas=4, collisions=40)]
        helfand = dict(n=64, nu=0.3, replicas=4, collisions=100, lags=41)
        tensor_plan = [dict(n=64, nu=0.3, e=0.9, bifos=(0.1, 10.0), replicas=4, collisions=30,
                            equilibrate=20.0, lags=21)]
        size_plan = [dict(n=256, nu=0.3, e=0.7, replicas=2, collisions=10, equilibrate=10.0,
                          snapshots=2, spacing=2.0)]
    else:
        steady_plan = ([dict(n=256, nu=nu, e=0.9, replicas=32, collisions=500)
                        for nu in (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)]
                       + [dict(n=256, nu=0.3, e=e, replicas=32, collisions=500)
                          for e in (0.6, 0.7, 0.8, 0.95, 0.98)])
        nemd_plan = [dict(n=256, nu=0.3, gamma=g, replicas=32, collisions=1000)
                     for g in (0.1, 0.2, 0.4, 0.8)]
        helfand = dict(n=256, nu=0.3, replicas=32, collisions=1000)
        tensor_plan = [dict(n=256, nu=nu, e=0.9, replicas=16, collisions=300)
                       for nu in (0.1, 0.2, 0.3, 0.4, 0.5)]
        size_plan = [dict(n=n, nu=nu, e=e, replicas=r, collisions=200)
                     for nu in (0.1, 0.3) for e in (0.9, 0.7)
                     for n, r in ((256, 16), (1024, 8), (4096, 4), (16384, 2))]
    if "steady" in args.only:
        _steady_and_nemd(args, steady_plan, nemd_plan, helfand)
    if "tensors" in args.only:
        _tensors(args, tensor_plan)
    if "sizes" in args.only:
        _sizes(args, size_plan)
    return 0


def _sizes(args, size_plan):
    """The steady states against box size (shear_flow_sizes.{csv,md},
    shear_clustering.png)."""
    cells = [size_cell(**p) for p in size_plan]
    rows = [row for row, _ in cells]
    lines = [
        "## Steady shear against box size: the homogeneous state and its structure", "",
        "psi/(gamma d)^2 beside the Enskog-Gaussian theory (a homogeneous state); the density "
        f"index: variance over mean of the disk counts in square bins of ~{DENSITY_BIN:g} d, "
        "and the band factor: S(k) of the density modes along y (the gradient) with k = 2 pi "
        "m/L, m = 1-3, each averaged over snapshots after the measurement; a homogeneous "
        "fluid gives S(0) = [d(nu Z)/d nu]^-1 for both.", "",
        "| N | L (d) | nu | e | path | psi/(gamma d)^2 | theory | ratio | eta | density index | "
        "band factor | S(0) homogeneous |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['n']} | {r['box_length']:.1f} | {r['nu']} | {r['e']} | {r['neighbours']} | "
            f"{r['temperature_ratio']:.4g} ± {r['temperature_ratio_sem']:.2g} | "
            f"{r['temperature_ratio_gaussian']:.4g} | "
            f"{r['temperature_ratio'] / r['temperature_ratio_gaussian']:.3f} | "
            f"{r['viscosity']:.4f} ± {r['viscosity_sem']:.2g} | "
            f"{r['density_index']:.3f} ± {r['density_index_sem']:.2g} | "
            f"{r['band_factor']:.3f} ± {r['band_factor_sem']:.2g} | {r['homogeneous_s0']:.3f} |")
    text = write_study_table(args.out, "shear_flow_sizes", rows, SIZE_COLUMNS, lines)
    _plot_clusters(cells, args.out)
    print(text)


def _plot_clusters(cells, out):
    """The largest box of each (nu, e): replica 0's disks at the last snapshot."""
    largest = {}
    for row, positions in cells:
        key = (row["nu"], row["e"])
        if key not in largest or row["n"] > largest[key][0]["n"]:
            largest[key] = (row, positions)
    plt = pyplot()
    fig, axes = plt.subplots(1, len(largest), figsize=(4.5 * len(largest), 5.0), squeeze=False)
    for ax, (row, positions) in zip(axes[0], sorted(largest.values(),
                                                   key=lambda c: (c[0]["nu"], c[0]["e"]))):
        ax.scatter(positions[:, 0], positions[:, 1], s=max(0.05, 2000.0 / row["n"]), c="k",
                   lw=0)
        ax.set_aspect("equal")
        ax.set_xlim(0, row["box_length"])
        ax.set_ylim(0, row["box_length"])
        ax.set_title(f"N = {row['n']}, nu = {row['nu']}, e = {row['e']}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    save_figure(fig, out, "shear_clustering.png", dpi=110)


def _steady_and_nemd(args, steady_plan, nemd_plan, helfand):
    """The steady-state and NEMD tables (shear_flow.{csv,md,png}, shear_flow_nemd.csv)."""
    steady = [steady_cell(**p) for p in steady_plan]
    nemd = [nemd_cell(**p) for p in nemd_plan]
    eq = transport_cell(**helfand)
    for r in nemd:
        r["viscosity_helfand"], r["viscosity_helfand_sem"] = eq["viscosity"], eq["viscosity_sem"]
    lines = ["## Inelastic steady shear", "",
             "| N | nu | e | psi/(gamma d)^2 | closure | ratio | gamma d/sqrt(psi) | eta | "
             "eta_Enskog | P_xx | P_yy | P_xy | N1 |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    gaussian_lines = [
        "## Against the Enskog theory of a sheared Maxwellian", "",
        "jaxdem.theory.enskog_steady_shear: the Enskog equation's balances of <c c> for an "
        "anisotropic Gaussian, g0 from Henderson's equation of state; no free parameter. "
        "Each measured value over the theory's.", "",
        "| N | nu | e | psi/(gamma d)^2 | theory | ratio | gamma d/sqrt(psi) | theory | "
        "eta | theory | ratio | P_xx - P_yy | theory |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in steady:
        lines.append(
            f"| {r['n']} | {r['nu']} | {r['e']} | {r['temperature_ratio']:.4g} ± "
            f"{r['temperature_ratio_sem']:.2g} | {r['temperature_ratio_theory']:.4g} | "
            f"{r['temperature_ratio'] / r['temperature_ratio_theory']:.3f} | "
            f"{r['shear_rate']:.3f} | {r['viscosity']:.4f} ± {r['viscosity_sem']:.2g} | "
            f"{r['viscosity_enskog']:.4f} | {r['p_xx']:.4f} | {r['p_yy']:.4f} | "
            f"{r['p_xy']:.4f} | {r['n1']:.4f} ± {r['n1_sem']:.2g} |")
        gaussian_lines.append(
            f"| {r['n']} | {r['nu']} | {r['e']} | {r['temperature_ratio']:.4g} ± "
            f"{r['temperature_ratio_sem']:.2g} | {r['temperature_ratio_gaussian']:.4g} | "
            f"{r['temperature_ratio'] / r['temperature_ratio_gaussian']:.3f} | "
            f"{r['shear_rate']:.3f} | {r['shear_rate_gaussian']:.3f} | "
            f"{r['viscosity']:.4f} ± {r['viscosity_sem']:.2g} | {r['viscosity_gaussian']:.4f} | "
            f"{r['viscosity'] / r['viscosity_gaussian']:.3f} | "
            f"{r['n1']:.4f} ± {r['n1_sem']:.2g} | {r['n1_gaussian']:.4f} |")
    nemd_lines = ["## NEMD viscosity of elastic disks (isokinetic)", "",
                  "| N | nu | gamma d/sqrt(psi) | eta (NEMD) | eta (Einstein-Helfand) | "
                  "(NEMD - EH)/sem | eta_Enskog |", "|---|---|---|---|---|---|---|"]
    for r in nemd:
        sem = math.hypot(r["viscosity_sem"], r["viscosity_helfand_sem"])
        nemd_lines.append(
            f"| {r['n']} | {r['nu']} | {r['shear_rate']:.3f} | {r['viscosity']:.4f} ± "
            f"{r['viscosity_sem']:.2g} | {r['viscosity_helfand']:.4f} ± "
            f"{r['viscosity_helfand_sem']:.2g} | "
            f"{(r['viscosity'] - r['viscosity_helfand']) / sem:+.1f} | "
            f"{r['viscosity_enskog']:.4f} |")
    fit_lines = temperature_fits(args.out, steady)
    text = write_study_table(args.out, "shear_flow", steady, STEADY_COLUMNS,
                             lines + [""] + gaussian_lines + [""] + fit_lines + [""]
                             + nemd_lines)
    write_study_table(args.out, "shear_flow_nemd", nemd, NEMD_COLUMNS, nemd_lines)
    _plot(steady, nemd, args.out)
    print(text)


def _tensors(args, tensor_plan):
    """The D and k tensors (shear_flow_tensors.{csv,md,png})."""
    tensors = [row for p in tensor_plan for row in tensor_cell(**p)]
    tensor_lines = [
        "## Transport tensors under steady shear", "",
        "D from the non-affine MSD (d sqrt(psi)); k from Hunt's channels with the fluid's "
        "gradient along y and along x, the fluid moving with the mean flow (rho c d "
        "sqrt(psi)); q_i = -k_ij dT/dx_j.", "",
        "| N | nu | e | gamma d/sqrt(psi) | D_xx | D_yy | D_xy | BiFo | k_xx/k_eq15 | "
        "k_yy/k_eq15 | k_xy/k_eq15 | k_yx/k_eq15 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in tensors:
        k = lambda name: (f"{r[f'k_{name}'] / r['k_eq15']:.3f} ± "
                          f"{r[f'k_{name}_sem'] / r['k_eq15']:.2g}")
        tensor_lines.append(
            f"| {r['n']} | {r['nu']} | {r['e']} | {r['shear_rate']:.3f} | "
            f"{r['d_xx']:.4f} ± {r['d_xx_sem']:.2g} | {r['d_yy']:.4f} ± {r['d_yy_sem']:.2g} | "
            f"{r['d_xy']:.4f} ± {r['d_xy_sem']:.2g} | {r['bifo']:g} | {k('xx')} | {k('yy')} | "
            f"{k('xy')} | {k('yx')} |")
    model_lines = [
        "## The D tensor against the relaxation model", "",
        "t_ab = <c_a c_b> (psi); zeta = t_yy/D_yy fixes the model's one rate; D_xx and D_xy "
        "then follow with no free parameter (jaxdem.theory.sheared_self_diffusion). "
        "The gaps D - model are taken replica by replica, in their own sem.", "",
        "| N | nu | e | gamma d/sqrt(psi) | t_xx | t_yy | t_xy | zeta | D_xx | model | "
        "(D - model)/sem | D_xy | model | (D - model)/sem |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    states = {}
    for r in tensors:                       # one row per state (its first BiFo's)
        states.setdefault((r["n"], r["nu"], r["e"]), r)
    for r in states.values():
        model_lines.append(
            f"| {r['n']} | {r['nu']} | {r['e']} | {r['shear_rate']:.3f} | {r['t_xx']:.4f} | "
            f"{r['t_yy']:.4f} | {r['t_xy']:.4f} | {r['zeta']:.3f} ± {r['zeta_sem']:.2g} | "
            f"{r['d_xx']:.4f} ± {r['d_xx_sem']:.2g} | {r['d_xx_model']:.4f} | "
            f"{r['d_xx_gap'] / r['d_xx_gap_sem']:+.1f} | "
            f"{r['d_xy']:.4f} ± {r['d_xy_sem']:.2g} | {r['d_xy_model']:.4f} | "
            f"{r['d_xy_gap'] / r['d_xy_gap_sem']:+.1f} |")
    gaussian_lines = [
        "## The D tensor against the Enskog theory of a sheared Maxwellian", "",
        "jaxdem.theory.enskog_sheared_diffusion: D = sym((N + A)^-1 T) with N the Enskog "
        "collision integral of a tracer in the sheared Maxwellian of the measured t_ab; "
        "'theory': no free parameter; c: the factor on N that gives the measured D_yy "
        "(jaxdem.theory.enskog_relaxation_scale), 'scaled': D_xx and D_xy at that c, the gaps "
        "replica by replica. T_gauss: the kinetic temperatures of enskog_steady_shear.", "",
        "| N | nu | e | t_xx | T_gauss xx | t_xy | T_gauss xy | D_yy | theory | c | D_xx | "
        "theory | scaled | (D - scaled)/sem | D_xy | theory | scaled | (D - scaled)/sem |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in states.values():
        gaussian_lines.append(
            f"| {r['n']} | {r['nu']} | {r['e']} | {r['t_xx']:.4f} | {r['t_xx_gaussian']:.4f} | "
            f"{r['t_xy']:.4f} | {r['t_xy_gaussian']:.4f} | "
            f"{r['d_yy']:.4f} ± {r['d_yy_sem']:.2g} | {r['d_yy_gaussian']:.4f} | "
            f"{r['gaussian_scale']:.3f} ± {r['gaussian_scale_sem']:.2g} | "
            f"{r['d_xx']:.4f} ± {r['d_xx_sem']:.2g} | {r['d_xx_gaussian']:.4f} | "
            f"{r['d_xx_gaussian_scaled']:.4f} | "
            f"{r['d_xx_gaussian_gap'] / r['d_xx_gaussian_gap_sem']:+.1f} | "
            f"{r['d_xy']:.4f} ± {r['d_xy_sem']:.2g} | {r['d_xy_gaussian']:.4f} | "
            f"{r['d_xy_gaussian_scaled']:.4f} | "
            f"{r['d_xy_gaussian_gap'] / r['d_xy_gaussian_gap_sem']:+.1f} |")
    fit_lines = diffusion_fits(args.out, list(states.values()))
    tensor_text = write_study_table(args.out, "shear_flow_tensors", tensors, TENSOR_COLUMNS,
                                    tensor_lines + [""] + model_lines + [""] + gaussian_lines
                                    + [""] + fit_lines)
    _plot_tensors(tensors, args.out)
    print(tensor_text)
