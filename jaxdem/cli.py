"""Command line: ``jaxdem simulate``, ``jaxdem bench`` and ``jaxdem fit``.

Contract: with ``--json`` exactly one JSON object goes to stdout (progress and
logs go to stderr).  Bad input exits with status 2 and one line
``jaxdem: error: <parameter> ...`` on stderr, before anything is compiled.
The JSON keys documented in README.md are a contract: later versions add keys,
never rename them.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump), exit status 2."""

    def error(self, message):
        self.exit(2, f"jaxdem: error: {message}\n")


from .jsonio import dumps as _dumps  # noqa: E402
from .scene import HORIZONS  # noqa: E402


def _load_positions(path, diameter):
    import numpy as np

    try:
        if path.endswith(".npy"):
            positions = np.load(path)
        else:
            positions = np.loadtxt(path, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:
        raise ValueError(f"positions: cannot read {path!r} ({exc})") from None
    return np.asarray(positions, dtype=float) / diameter


def _number_list(name):
    def parse(text):
        try:
            return tuple(float(v) for v in text.split(",") if v.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} must be a comma-separated list of numbers, got {text!r}") from None
    return parse


def _simulate(args) -> int:
    from .sharding import device_request

    devices = device_request(args.devices)
    from .driver import simulate
    from .scene import Scene

    if not (math.isfinite(args.diameter) and args.diameter > 0):
        raise ValueError(f"diameter must be a finite number > 0, got {args.diameter}")
    if args.slices is not None and args.slices < 1:
        raise ValueError(f"slices must be an integer >= 1, got {args.slices}")
    scene = Scene(n_disks=args.n, solid_fraction=args.nu, dtype=args.dtype,
                  bifo=args.bifo, sigma=args.sigma, slices=args.slices or 0,
                  diffusion=args.diffusion, speed_bins=args.speed_bins,
                  horizons=args.horizons)
    positions = _load_positions(args.positions, args.diameter) if args.positions else None
    result = simulate(scene, replicas=args.replicas, collisions_per_particle=args.collisions,
                      equilibrate=args.equilibrate, seed=args.seed, positions=positions,
                      progress=args.progress, target_sem=args.target_sem,
                      target_quantity=args.target_quantity, devices=devices)
    summary = result.summary()
    text = _dumps(summary)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "summary.json"), "w") as fh:
            fh.write(text + "\n")
        _write_replicas_csv(os.path.join(args.out, "replicas.csv"), result)
        if result.curves:
            _write_curves_csv(os.path.join(args.out, "diffusion_curves.csv"), result)
    if args.json:
        print(text)
    else:
        _print_human(summary)
    return 0


def _write_replicas_csv(path, result):
    from .status import status_name

    columns = []  # (header, values over replicas); per-channel arrays get a _c<i> suffix
    for name, values in result.per_replica.items():
        if values.ndim == 1:
            columns.append((name, values))
        else:
            columns.extend((f"{name}_c{c}", values[:, c]) for c in range(values.shape[1]))
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["replica", "status"] + [h for h, _ in columns])
        for r in range(result.replicas):
            writer.writerow([r, status_name(result.status[r])]
                            + [repr(float(v[r])) for _, v in columns])


def _write_curves_csv(path, result):
    """Ensemble MSD and VACF against lag time (d, d/sqrt(psi), psi units), mean and sem."""
    from .stats import mean_sem

    curves, healthy = result.curves, result.healthy
    names = ["msd_xx", "msd_yy", "msd_xy", "vacf_xx", "vacf_yy"]
    data = [curves["msd"][:, :, c] for c in range(3)] + [curves["vacf"][:, :, c] for c in range(2)]
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["lag_time"] + [f"{n}{s}" for n in names for s in ("", "_sem")])
        for g, t in enumerate(curves["lag_time"]):
            row = [repr(float(t))]
            for values in data:
                q = mean_sem(values[:, g], healthy)
                row += [repr(q["mean"]), repr(q["sem"])]
            writer.writerow(row)


def _print_human(summary):
    out = sys.stdout
    out.write(f"N = {summary['n']}, nu = {summary['nu']}, L = {summary['box_length']:.4f} d, "
              f"{summary['replicas']} replicas, {summary['collisions_per_particle']:g} "
              f"collisions/particle ({summary['dtype']})\n")
    out.write(f"{summary['collisions_total']} collisions in {summary['wall_seconds']:.2f} s "
              f"({summary['collisions_per_second']:.3g}/s; compile {summary['compile_seconds']:.2f} s)\n")
    theory = summary["theory"]
    for key, label in (("mean_free_path", "lambda/d"), ("collision_frequency", "omega d/sqrt(psi)"),
                       ("pressure", "Z = PA/(N m psi)"), ("granular_temperature", "psi/u_m^2"),
                       ("energy_drift", "energy drift"), ("momentum", "|P|/(m sqrt(psi))"),
                       ("min_separation", "r_min/d")):
        q = summary[key]
        line = f"  {label:>20s} = {q['mean']:.6g} +- {q['sem']:.2g}"
        if key in theory:
            line += f"   (kinetic theory {theory[key]:.6g})"
        out.write(line + "\n")
    out.write(f"  status: {summary['status']}\n")
    if "diffusion" in summary:
        d = summary["diffusion"]
        out.write("  D/(d sqrt(psi)):" + "".join(
            f"  {k} {d[k]['mean']:.5g} +- {d[k]['sem']:.2g}" for k in ("xx", "yy", "xy", "green_kubo"))
            + f"   (eq. 17: {d['theory']:.5g})\n")
    for e in summary.get("conductivity", []):
        line = (f"  BiFo {e['bifo']:<9.4g} sigma {e['sigma']:<9.4g} k_flux {e['k_flux']['mean']:.5g}"
                f" +- {e['k_flux']['sem']:.2g}")
        if e["k_slices"] is not None:
            line += f"  k_slices {e['k_slices']['mean']:.5g} +- {e['k_slices']['sem']:.2g}"
        line += (f"  k/k(eq.16) {e['k_ratio']['mean']:.4f} +- {e['k_ratio']['sem']:.2g}"
                 f"  (eq. 22: {e['theory']['k_ratio_eq22']:.4f})")
        out.write(line + "\n")


def _bench(args) -> int:
    from .bench import run_bench

    return run_bench(args)


def _add_cache_argument(parser):
    parser.add_argument(
        "--compile-cache", metavar="DIR|off", default=None,
        help="JAX's persistent compilation cache (default: $JAXDEM_COMPILE_CACHE, else "
             "~/.cache/jaxdem/xla; 'off': none): a repeated scene skips its compile")


def _parser():
    parser = _Parser(prog="jaxdem", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", help="run a replica ensemble and report observables")
    sim.add_argument("--n", type=int, default=64, help="number of disks N (>= 2)")
    sim.add_argument("--nu", type=float, default=0.3, help="solid fraction nu")
    sim.add_argument("--replicas", type=int, default=16, help="independent replicas (>= 1)")
    sim.add_argument("--collisions", type=float, default=200.0,
                     help="collisions per particle measured (2 x collisions / N)")
    sim.add_argument("--equilibrate", type=float, default=50.0,
                     help="collisions per particle discarded first")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--dtype", choices=["float64", "float32"], default="float64")
    sim.add_argument("--horizons", choices=HORIZONS, default="auto",
                     help="periodic-image horizons per pair (dilute boxes) or per row (dense "
                          "boxes; cheaper rows); auto: row when (L/2 - 1) >= 8 lambda")
    sim.add_argument("--positions", help="CSV (x,y per line) or .npy of initial positions")
    sim.add_argument("--diameter", type=float, default=1.0,
                     help="disk diameter in the units of --positions (default 1)")
    sim.add_argument("--bifo", type=_number_list("bifo"), default=(),
                     help="thermal channels by Biot-Fourier number, e.g. 0.01,0.1,1,10")
    sim.add_argument("--sigma", type=_number_list("sigma"), default=(),
                     help="thermal channels by time constant sigma (d/sqrt(psi)), e.g. 0,inf,2.5")
    sim.add_argument("--slices", type=int, default=None,
                     help="K >= 1 horizontal slices for the eq. 20 estimator (needs channels)")
    sim.add_argument("--diffusion", action="store_true",
                     help="measure self-diffusion (MSD slope and Green-Kubo VACF integral)")
    sim.add_argument("--speed-bins", type=int, default=0,
                     help="bins of C/C_bar for the time between collisions vs speed (Fig. 6)")
    sim.add_argument("--target-sem", type=float, default=None,
                     help="stop when the relative sem of --target-quantity reaches this "
                          "(--collisions is then the maximum)")
    sim.add_argument("--target-quantity", default="mean_free_path",
                     help="mean_free_path, collision_frequency, pressure or k_flux (first channel)")
    sim.add_argument("--devices", type=int, default=None,
                     help="split the replicas over this many devices (default and 0: all local "
                          "devices, on a CPU one per core; 1: one device)")
    sim.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    sim.add_argument("--out", help="directory for summary.json and replicas.csv")
    sim.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="progress bar on stderr (default: when stderr is a terminal)")
    _add_cache_argument(sim)
    sim.set_defaults(func=_simulate)

    bench = sub.add_parser("bench", help="collisions per second, jaxdem vs the NumPy reference")
    from .bench import add_bench_arguments

    add_bench_arguments(bench)
    _add_cache_argument(bench)
    bench.set_defaults(func=_bench)

    from .fit import add_fit_subcommand

    add_fit_subcommand(sub)
    return parser


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        if hasattr(args, "compile_cache"):
            from .config import compile_cache

            compile_cache(args.compile_cache)
        return args.func(args)
    except ValueError as exc:
        sys.stderr.write(f"jaxdem: error: {exc}\n")
        return 2


if __name__ == "__main__":
    sys.exit(main())
