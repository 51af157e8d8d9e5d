"""Binary hard-disk mixtures against kinetic theory: the validation study of disks
of their own sizes and masses.

Public: :func:`mixture_cell`, :func:`main` (``scripts/mixtures.py``; ``--quick``
runs in the tests).

What is checked (formulas in :mod:`jaxdem.theory`): an elastic mixture in
equilibrium, measured pressure (the collisional virial with reduced masses,
:mod:`jaxdem.observers.virial`) and collision frequency per disk against the
contact values of Jenkins & Mancini (1987), g_ij = 1/(1 - nu) + (9/16) nu/(1 -
nu)^2 (d_i d_j / d_ij)(M1/M2), which reduce to Henderson's eq. 11 for one
species: Z = 1 + (pi/2) n sum x_i x_j d_ij^2 g_ij, and omega = sum_i x_i sum_j
2 n_j g_ij d_ij sqrt(pi psi/(2 mu_ij)).  Like Henderson's monodisperse g0, the
closure is good to ~1 % up to nu ~ 0.5 and over-predicts above (Luding & Santos
2004 measured the same trend; the README's monodisperse g0 check shows it too).
Where no closed form exists -- transport of mixtures, their cooling state --
nothing is compared.
"""

from __future__ import annotations


from .driver import simulate
from .outputs import pyplot, save_figure, study_arguments, write_study_table
from .scene import Scene
from .stats import against_theory

__all__ = ["mixture_cell", "main", "COLUMNS"]

COLUMNS = ["n", "nu", "diameters", "masses", "replicas", "collisions", "pressure",
           "pressure_sem", "pressure_theory", "collision_frequency", "collision_frequency_sem",
           "collision_frequency_theory", "status"]


def mixture_cell(n, nu, diameters="binary:1,1.4,0.5", masses="area", replicas=16,
                 collisions=150, equilibrate=50.0, seed=0):
    """One equilibrium run of a mixture: measured Z and omega against the theory."""
    scene = Scene(n, nu, diameters=diameters, masses=masses)
    summary = simulate(scene, replicas=replicas, collisions_per_particle=collisions,
                       equilibrate=equilibrate, seed=seed, progress=False).summary()
    th = summary["theory"]
    return {
        "n": n, "nu": nu, "diameters": diameters, "masses": masses, "replicas": replicas,
        "collisions": collisions,
        "pressure": summary["pressure"]["mean"], "pressure_sem": summary["pressure"]["sem"],
        "pressure_theory": th["pressure"],
        "collision_frequency": summary["collision_frequency"]["mean"],
        "collision_frequency_sem": summary["collision_frequency"]["sem"],
        "collision_frequency_theory": th["collision_frequency"],
        "status": ",".join(f"{k}:{v}" for k, v in summary["status"].items() if v),
    }


def _plot(rows, out):
    plt = pyplot()

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, key, label in ((axes[0], "pressure", "Z = PA/(N T)"),
                           (axes[1], "collision_frequency", "omega [sqrt(psi)/d]")):
        for spec in sorted({(r["diameters"], r["masses"]) for r in rows}):
            sel = [r for r in rows if (r["diameters"], r["masses"]) == spec]
            line = ax.plot([r["nu"] for r in sel], [r[f"{key}_theory"] for r in sel], "-",
                           label=f"Jenkins-Mancini, {spec[0]}, masses {spec[1]}")[0]
            ax.errorbar([r["nu"] for r in sel], [r[key] for r in sel],
                        [r[f"{key}_sem"] for r in sel], fmt="o", capsize=3,
                        color=line.get_color(), label="jaxdem")
        ax.set_xlabel("nu")
        ax.set_ylabel(label)
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    save_figure(fig, out, "mixtures.png")


def main(argv=None):
    args = study_arguments("binary hard-disk mixtures against kinetic theory", argv)
    if args.quick:
        plan = [dict(n=64, nu=nu) for nu in (0.2, 0.4)]
    else:
        plan = [dict(n=256, nu=nu, replicas=32, collisions=300)
                for nu in (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)]
        plan += [dict(n=256, nu=nu, replicas=32, collisions=300, diameters="binary:1,2,0.8",
                      masses="equal") for nu in (0.2, 0.4, 0.5)]
    rows = [mixture_cell(**p) for p in plan]
    lines = ["| N | diameters | masses | nu | Z | Z (JM) | diff/sem | omega | omega (JM) | "
             "diff/sem |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['n']} | {r['diameters']} | {r['masses']} | {r['nu']} | "
            f"{against_theory(r, 'pressure')} | {against_theory(r, 'collision_frequency')} |")
    text = write_study_table(args.out, "mixtures", rows, COLUMNS, lines)
    _plot(rows, args.out)
    print(text)
    return 0
