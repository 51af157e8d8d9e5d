"""The gas's own transport coefficients at rest, against Enskog: the validation study
of the Einstein-Helfand measurement (:mod:`jaxdem.observers.transport`).

Public: :func:`transport_cell`, :func:`main` (``scripts/gas_transport.py``).

What is checked: the shear viscosity eta and thermal conductivity lambda of
elastic hard disks, from the slopes of the Helfand moments' mean-square
increments, against the Enskog values of Gass (1971)
(:func:`jaxdem.theory.enskog_viscosity`, :func:`jaxdem.theory.enskog_conductivity`,
first Sonine order, Henderson's g0).  In two dimensions the velocity and
stress autocorrelations decay as 1/t (Alder & Wainwright), so both
coefficients of a periodic box grow with ln N and have no infinite-system
limit; the study runs two sizes and reports N beside every number.
"""

from __future__ import annotations


from .driver import simulate
from .outputs import pyplot, save_figure, study_arguments, write_study_table
from .scene import Scene
from .stats import against_theory

__all__ = ["transport_cell", "main", "COLUMNS"]

COLUMNS = ["n", "nu", "replicas", "collisions", "viscosity", "viscosity_sem",
           "viscosity_theory", "thermal_conductivity", "thermal_conductivity_sem",
           "thermal_conductivity_theory", "status"]


def transport_cell(n, nu, replicas=32, collisions=400, lags=161, equilibrate=20.0, seed=0):
    """One equilibrium run: Einstein-Helfand eta and lambda against Enskog."""
    scene = Scene(n, nu, transport=True, diffusion_lags=lags)
    summary = simulate(scene, replicas=replicas, collisions_per_particle=collisions,
                       equilibrate=equilibrate, seed=seed, progress=False).summary()
    t = summary["transport"]
    row = {"n": n, "nu": nu, "replicas": replicas, "collisions": collisions,
           "status": ",".join(f"{k}:{v}" for k, v in summary["status"].items() if v)}
    for key in ("viscosity", "thermal_conductivity"):
        row[key], row[f"{key}_sem"] = t[key]["mean"], t[key]["sem"]
        row[f"{key}_theory"] = t["theory"][key]
    return row


def _plot(rows, out):
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, label in ((axes[0], "viscosity", "eta / eta_Enskog"),
                           (axes[1], "thermal_conductivity", "lambda / lambda_Enskog")):
        for n in sorted({r["n"] for r in rows}):
            sel = [r for r in rows if r["n"] == n]
            ax.errorbar([r["nu"] for r in sel], [r[key] / r[f"{key}_theory"] for r in sel],
                        [r[f"{key}_sem"] / r[f"{key}_theory"] for r in sel], fmt="o-",
                        capsize=3, label=f"jaxdem, N = {n}")
        ax.axhline(1.0, color="k", lw=0.8, label="Enskog (Gass 1971)")
        ax.set_xlabel("nu")
        ax.set_ylabel(label)
        ax.legend(fontsize=7)
    save_figure(fig, out, "gas_transport.png")


def main(argv=None):
    args = study_arguments("viscosity and conductivity of the hard-disk gas", argv)
    if args.quick:
        plan = [dict(n=64, nu=0.3)]
    else:
        plan = [dict(n=n, nu=nu, replicas=32 if n == 64 else 16, collisions=1000)
                for n in (64, 256) for nu in (0.1, 0.2, 0.3, 0.4, 0.5)]
    rows = [transport_cell(**p) for p in plan]
    lines = ["| N | nu | eta | eta (Enskog) | diff/sem | ratio | lambda | lambda (Enskog) | "
             "diff/sem | ratio |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ratio = {k: r[k] / r[f"{k}_theory"] for k in ("viscosity", "thermal_conductivity")}
        lines.append(
            f"| {r['n']} | {r['nu']} | {against_theory(r, 'viscosity')} | "
            f"{ratio['viscosity']:.3f} | {against_theory(r, 'thermal_conductivity')} | "
            f"{ratio['thermal_conductivity']:.3f} |")
    text = write_study_table(args.out, "gas_transport", rows, COLUMNS, lines)
    _plot(rows, args.out)
    print(text)
    return 0
