"""Command line: ``jaxdem simulate``, ``resume``, ``render``, ``bench`` and ``fit``.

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
import re
import sys

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump), exit status 2, and no
    abbreviated flags (``--rep`` is not ``--replicas``)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message):
        self.exit(2, f"jaxdem: error: {message}\n")


from .jsonio import dumps as _dumps  # noqa: E402
from .bench import lanes_argument  # noqa: E402
from .scene import GRADIENT_AXES, HORIZONS, NEIGHBOURS  # noqa: E402


def _load_positions(path, diameter):
    """Positions from CSV (``x,y`` or ``x,y,diameter`` per line), ``.npy`` or a GSD frame
    (``FILE.gsd`` for the last frame, ``FILE.gsd:K`` for frame K), divided by
    ``diameter``: (N, 2), or (N, 3) with each disk's diameter last; and the frame's box
    length in d (None for CSV and .npy, which hold no box)."""
    import numpy as np

    base, _, frame = path.rpartition(":") if ".gsd:" in path else (path, "", "")
    if base.endswith(".gsd"):
        from .trajectory import read_frame

        try:
            index = int(frame) if frame else -1
        except ValueError:
            raise ValueError(f"positions: frame of {path!r} must be an integer") from None
        positions, box_length, diameters = read_frame(base, index)
        if diameters is not None and not np.allclose(diameters, diameters.flat[0]):
            positions = np.column_stack([positions, diameters])
        return positions / diameter, box_length / diameter
    try:
        if path.endswith(".npy"):
            positions = np.load(path, allow_pickle=False)
        else:
            positions = np.loadtxt(path, delimiter=",", ndmin=2)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"positions: cannot read {path!r} ({exc})") from None
    return np.asarray(positions, dtype=float) / diameter, None


def _check_frame_box(path, frame_box, scene, n_file):
    """A GSD frame restarts the scene it came from: its box must be the scene's (a
    frame from a denser box would sit in one corner of a larger one, a uniform gas
    only in name), so --n and --nu must give the frame's box length (to 1e-6: GSD
    stores the box in float32)."""
    if frame_box is None:
        return
    if n_file != scene.n_disks:
        raise ValueError(f"positions: the frame in {path!r} holds {n_file} disks, but --n is "
                         f"{scene.n_disks}")
    if abs(frame_box - scene.box_length) <= 1e-6 * scene.box_length:
        return
    raise ValueError(
        f"positions: the frame in {path!r} has box length {frame_box:.6g} d, but --n "
        f"{scene.n_disks} --nu {scene.solid_fraction:.6g} gives {scene.box_length:.6g} d; give "
        f"the frame's --nu {scene.solid_fraction * (scene.box_length / frame_box) ** 2:.6g}")


def _load_column(name, path):
    """One number per disk from a CSV (one per line) or ``.npy`` file."""
    import numpy as np

    try:
        values = np.load(path, allow_pickle=False) if path.endswith(".npy") \
            else np.loadtxt(path, delimiter=",", ndmin=1)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        forms = ("binary:d1,d2,x1, uniform:lo,hi or " if name == "diameters" else "")
        raise ValueError(f"{name}: cannot read {path!r} ({exc}); give {forms}a file with one "
                         f"number per disk (.csv, .npy)") from None
    values = np.asarray(values, dtype=float)
    if values.ndim != 1:
        raise ValueError(f"{name}: {path!r} must hold one number per disk, got shape "
                         f"{values.shape}")
    return tuple(values.tolist())


def _number_list(name):
    def parse(text):
        if not text.strip():
            return ()                        # an empty value: none
        try:                                 # "1,,2", "1," or ",": float("") refuses
            return tuple(float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} must be a comma-separated list of numbers, got {text!r}") from None
    return parse


def _given(value, default):
    """``value``, or ``default`` where the flag is absent (None; 0 is a value)."""
    return default if value is None else value


#: ``jaxdem simulate`` flags that define a run (recorded in summary.json's
#: ``provenance.arguments``; ``--config`` reads them back).
RUN_ARGUMENTS = ("n", "nu", "replicas", "collisions", "equilibrate", "seed", "dtype", "horizons",
                 "positions", "diameter", "bifo", "sigma", "slices", "diffusion", "speed_bins",
                 "target_sem", "target_quantity", "devices", "trajectory", "every",
                 "trajectory_replica", "chunk_seconds", "restitution", "restitution_threshold",
                 "tc_model", "cooling", "roughness", "friction", "beta0", "inertia",
                 "spin_ratio", "diameters", "masses", "stress", "transport", "nusselt",
                 "contact_conductance", "shear_rate", "thermostat", "heat_capacity", "biot", "profiles",
                 "walls", "wall_restitution", "wall_roughness", "gravity",
                 "wall_temperatures", "wall_conductance", "neighbours", "cell_capacity",
                 "gradient_axis", "parallel_events")

#: Exit status of a run that ended with no healthy replica, and of interrupted runs.
EXIT_NO_HEALTHY = 3
EXIT_SIGNAL = {"SIGINT": 130, "SIGTERM": 143}


#: How ``provenance.arguments`` records a non-finite number (JSON has none, and the
#: summary's writer turns inf and NaN into null, which for a flag means "not given").
_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


#: Run flags whose values are words or paths (a file may be called "inf").
_TEXT_ARGUMENTS = frozenset({"dtype", "horizons", "positions", "diameters", "masses",
                             "target_quantity", "trajectory", "walls", "neighbours",
                             "gradient_axis", "parallel_events"})


def _recorded(value):
    """A flag's value as ``provenance.arguments`` holds it: lists for tuples, and
    "inf", "-inf" or "nan" for a non-finite number (``--sigma 0,inf``)."""
    if isinstance(value, tuple):
        return [_recorded(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def _replayed(name, value):
    """A recorded flag value read back: "inf", "-inf" and "nan" as numbers, and in a
    number list a null as inf (summaries before 2026-12-25 wrote ``--sigma 0,inf`` as
    [0.0, null]; inf is the one non-finite value a number list takes)."""
    if isinstance(value, list):
        return tuple(math.inf if v is None else _replayed(name, v) for v in value)
    if isinstance(value, str) and value.lower() in _NON_FINITE and name not in _TEXT_ARGUMENTS:
        return _NON_FINITE[value.lower()]
    return value


def _arguments(args) -> dict:
    return {name: _recorded(getattr(args, name, None)) for name in RUN_ARGUMENTS}


def _sizes_from(args, file_diameters=None):
    """``Scene`` diameters and masses from --diameters, --masses and a diameter column
    of --positions (in d)."""
    spec = args.diameters
    if spec is not None and file_diameters is not None:
        raise ValueError("diameters: give them either as --positions' third column or with "
                         "--diameters, not both")
    if spec is not None and not spec.startswith(("binary:", "uniform:")):
        spec = _load_column("diameters", spec)
    if file_diameters is not None:
        spec = tuple(float(d) for d in file_diameters)
    masses = args.masses
    if masses not in ("area", "equal"):
        masses = _load_column("masses", masses)
    return spec, masses


def _scene_from(args, file_diameters=None):
    from .scene import Scene

    if not (math.isfinite(args.diameter) and args.diameter > 0):
        raise ValueError(f"diameter must be a finite number > 0, got {args.diameter}")
    if args.diameter != 1.0 and not args.positions:
        raise ValueError("diameter only scales --positions: give --positions too")
    if args.slices is not None and args.slices < 1:
        raise ValueError(f"slices must be an integer >= 1, got {args.slices}")
    diameters, masses = _sizes_from(args, file_diameters)
    return Scene(n_disks=args.n, solid_fraction=args.nu, dtype=args.dtype,
                 bifo=args.bifo, sigma=args.sigma, slices=args.slices or 0,
                 diffusion=args.diffusion, speed_bins=args.speed_bins,
                 horizons=args.horizons, restitution=args.restitution,
                 restitution_threshold=args.restitution_threshold, tc=args.tc_model,
                 cooling=args.cooling, roughness=args.roughness, friction=args.friction,
                 beta0=args.beta0, inertia=args.inertia, spin_ratio=args.spin_ratio,
                 diameters=diameters, masses=masses, stress=args.stress,
                 transport=args.transport, nusselt=args.nusselt,
                 contact_conductance=args.contact_conductance, shear_rate=args.shear_rate,
                 thermostat=args.thermostat, heat_capacity=args.heat_capacity,
                 biot=args.biot, profiles=args.profiles, walls=args.walls,
                 wall_restitution=args.wall_restitution, wall_roughness=args.wall_roughness,
                 gravity=args.gravity, wall_temperatures=args.wall_temperatures,
                 wall_conductance=args.wall_conductance, neighbours=args.neighbours,
                 cell_capacity=args.cell_capacity,
                 gradient_axis=getattr(args, "gradient_axis", None) or "y",
                 parallel_events=_given(getattr(args, "parallel_events", None), "auto"))


def _trajectory_from(args, append=False):
    if args.trajectory is None:
        if args.every is not None:
            raise ValueError("every: needs --trajectory FILE.gsd")
        return None
    from .trajectory import GSDTrajectory

    if not args.trajectory.endswith(".gsd"):
        raise ValueError(f"trajectory: the file must end in .gsd, got {args.trajectory!r}")
    if args.every is None:
        raise ValueError("trajectory: give --every T (collisions per particle between frames)")
    folder = os.path.dirname(os.path.abspath(args.trajectory))
    if not os.path.isdir(folder) or not os.access(folder, os.W_OK):
        raise ValueError(f"trajectory: cannot write into {folder!r}")
    return GSDTrajectory(args.trajectory, args.every, args.trajectory_replica, append=append)


def _results_only_on_stdout():
    """Keep stdout for the results in a distributed run.  The collectives' native
    library (Gloo) prints its connection lines ("[Gloo] Rank 0 is connected to 1 peer
    ranks ...") on file descriptor 1, ahead of ``--json``'s object, so a reader of
    process 0's stdout got no JSON.  File descriptor 1 now points at stderr, and
    Python's ``sys.stdout`` at a copy of the old descriptor 1."""
    sys.stdout.flush()
    try:
        results = os.dup(1)
        os.dup2(2, 1)
    except OSError:                    # no descriptors to move (an embedded interpreter)
        return
    sys.stdout = os.fdopen(results, "w", encoding=getattr(sys.stdout, "encoding", None)
                           or "utf-8", buffering=1)


def _simulate(args) -> int:
    from .sharding import device_request

    if args.num_processes is not None or args.coordinator is not None \
            or args.process_id is not None:
        from .distributed import initialize

        _results_only_on_stdout()
        initialize(args.coordinator, args.num_processes, args.process_id)
    devices = device_request(args.devices)
    from .driver import simulate
    from .outputs import check_output_dir

    positions, frame_box = (_load_positions(args.positions, args.diameter) if args.positions
                            else (None, None))
    file_diameters = None
    if positions is not None and positions.ndim == 2 and positions.shape[1] == 3:
        positions, file_diameters = positions[:, :2], positions[:, 2]
    scene = _scene_from(args, file_diameters)
    _check_frame_box(args.positions, frame_box, scene,
                     None if positions is None else len(positions))
    if args.checkpoint_every is not None and not args.out:
        raise ValueError("checkpoint-every: checkpoints go to the output directory; give --out DIR")
    import jax

    distributed = jax.process_count() > 1
    if distributed and args.checkpoint_every is not None:
        raise ValueError("checkpoint-every is not available in a distributed run")
    # a distributed run keeps no checkpoint, and only process 0 writes the outputs
    out = None
    if args.out and jax.process_index() == 0:
        out = check_output_dir(args.out, force=args.force)
    trajectory = _trajectory_from(args)
    result = simulate(scene, replicas=args.replicas, collisions_per_particle=args.collisions,
                      equilibrate=args.equilibrate, seed=args.seed, positions=positions,
                      progress=args.progress, target_sem=args.target_sem,
                      target_quantity=args.target_quantity, devices=devices,
                      checkpoint=os.path.join(out, "checkpoint.npz") if out and not distributed
                      else None,
                      checkpoint_every=args.checkpoint_every, trajectory=trajectory,
                      chunk_seconds=args.chunk_seconds,
                      run_info={"command_line": sys.argv, "arguments": _arguments(args)})
    return _report(args, result, out)


def _report(args, result, out) -> int:
    """Print and write a result; the exit status.  In a distributed run every
    process holds the whole result and only process 0 prints and writes it."""
    import jax

    summary = result.summary()
    if jax.process_index() != 0:
        return 0 if summary["status"].get("ok") else EXIT_NO_HEALTHY
    files = {}
    if out:
        from .outputs import file_manifest

        files = {"replicas.csv": _replicas_csv(result).encode()}
        if result.curves:
            files["diffusion_curves.csv"] = _curves_csv(result).encode()
        if "profiles" in summary:
            files["profiles.csv"] = _profiles_csv(summary["profiles"]).encode()
        summary["files"] = file_manifest(files)
    text = _dumps(summary)
    if args.json:
        print(text)
        sys.stdout.flush()
    else:
        _print_human(summary)
    if out:
        from .outputs import write_set

        files["summary.json"] = (text + "\n").encode()
        write_set(out, files, keep=("checkpoint.npz",))
    if result.interrupted:
        where = (f"partial results and a checkpoint in {out}; continue with: jaxdem resume {out}"
                 if out else "nothing saved (no --out)")
        sys.stderr.write(f"jaxdem: interrupted ({result.interrupted}): {where}\n")
        return EXIT_SIGNAL.get(result.interrupted, 1)
    if not summary["status"].get("ok"):
        bad = ", ".join(f"{k} {v}" for k, v in summary["status"].items() if v and k != "ok")
        sys.stderr.write(f"jaxdem: error: no healthy replica ({bad} of {result.replicas}); "
                         "nothing was measured\n")
        return EXIT_NO_HEALTHY
    return 0


def _resume(args) -> int:
    from .checkpoint import load
    from .driver import simulate
    from .outputs import check_output_dir
    from .sharding import device_request

    path = os.path.join(os.path.abspath(args.dir), "checkpoint.npz")
    if not os.path.isfile(path):
        raise ValueError(f"resume: no checkpoint.npz in {args.dir!r}")
    out = check_output_dir(args.dir, force=True)
    meta = load(path).meta
    arguments = meta["info"].get("run_info", {}).get("arguments") or {}
    trajectory = None
    if arguments.get("trajectory"):
        ns = argparse.Namespace(**{k: arguments.get(k) for k in ("trajectory", "every",
                                                                  "trajectory_replica")})
        trajectory = _trajectory_from(ns, append=True)
    result = simulate(resume=path, progress=args.progress, devices=device_request(args.devices),
                      checkpoint=path, checkpoint_every=args.checkpoint_every,
                      trajectory=trajectory,
                      run_info={"command_line": sys.argv, "arguments": arguments,
                                "resumed_from": path})
    return _report(args, result, out)


def _replicas_csv(result) -> str:
    import io

    from .status import status_name

    columns = []  # (header, values over replicas); per-channel arrays get a _c<i> suffix
    for name, values in result.per_replica.items():
        if values.ndim == 1:
            columns.append((name, values))
        elif values.ndim == 2:
            columns.extend((f"{name}_c{c}", values[:, c]) for c in range(values.shape[1]))
        else:          # per channel and bin (theta profiles): _c<i>_b<j>
            columns.extend((f"{name}_c{c}_b{b}", values[:, c, b])
                           for c in range(values.shape[1]) for b in range(values.shape[2]))
    fh = io.StringIO()
    writer = csv.writer(fh)
    writer.writerow(["replica", "status"] + [h for h, _ in columns])
    for r in range(result.replicas):
        writer.writerow([r, status_name(result.status[r])]
                        + [repr(float(v[r])) for _, v in columns])
    return fh.getvalue()


def _curves_csv(result) -> str:
    """Ensemble MSD and VACF against lag time (d, d/sqrt(psi), psi units), mean and sem."""
    import io

    from .stats import mean_sem

    curves, healthy = result.curves, result.healthy
    names = ["msd_xx", "msd_yy", "msd_xy", "vacf_xx", "vacf_yy"]
    data = [curves["msd"][:, :, c] for c in range(3)] + [curves["vacf"][:, :, c] for c in range(2)]
    fh = io.StringIO()
    writer = csv.writer(fh)
    writer.writerow(["lag_time"] + [f"{n}{s}" for n in names for s in ("", "_sem")])
    for g, t in enumerate(curves["lag_time"]):
        row = [repr(float(t))]
        for values in data:
            q = mean_sem(values[:, g], healthy)
            row += [repr(q["mean"]), repr(q["sem"])]
        writer.writerow(row)
    return fh.getvalue()


def _profiles_csv(profiles) -> str:
    """The profiles of the summary, one row per bin of y (mean and sem of each)."""
    import io

    names = ["solid_fraction", "velocity_x", "velocity_y", "temperature"]
    fh = io.StringIO()
    writer = csv.writer(fh)
    writer.writerow(["y"] + [f"{n}{s}" for n in names for s in ("", "_sem")])
    for b, y in enumerate(profiles["y"]):
        writer.writerow([repr(float(y))] + [repr(float(profiles[n][k][b])) for n in names
                                            for k in ("mean", "sem")])
    return fh.getvalue()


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
    if "stress" in summary:
        s = summary["stress"]
        out.write("  stress (m psi/d^2):" + "".join(
            f"  {k} {s[k]['mean']:.5g} +- {s[k]['sem']:.2g}" for k in ("xx", "yy", "xy")) + "\n")
    if "transport" in summary:
        t = summary["transport"]
        out.write(f"  transport (Einstein-Helfand, N = {t['n']}): viscosity "
                  f"{t['viscosity']['mean']:.5g} +- {t['viscosity']['sem']:.2g} (Enskog "
                  f"{t['theory']['viscosity']:.5g}); thermal conductivity "
                  f"{t['thermal_conductivity']['mean']:.5g} +- "
                  f"{t['thermal_conductivity']['sem']:.2g} (Enskog "
                  f"{t['theory']['thermal_conductivity']:.5g})\n")
    if "cooling" in summary:
        c = summary["cooling"]
        th = c["theory"]
        out.write(f"  cooling: psi/psi_0 = {c['psi'][-1]:.4g} at tau = {c['tau'][-1]:.4g}; kappa = "
                  f"{c['kappa']['mean']:.5g} +- {c['kappa']['sem']:.2g} (Maxwell "
                  f"{th['kappa_maxwell']:.5g}, Sonine {th['kappa_sonine']:.5g}); a2 = "
                  f"{c['a2_late']['mean']:.4f} +- {c['a2_late']['sem']:.2g} (vNE "
                  f"{th['a2_sonine']:.4f}); Haff t0 = {c['haff_t0']['mean']:.4g} "
                  f"(Enskog {th['haff_t0']:.4g})\n")
    for e in summary.get("conductivity", []):
        line = (f"  BiFo {e['bifo']:<9.4g} sigma {e['sigma']:<9.4g} k_flux {e['k_flux']['mean']:.5g}"
                f" +- {e['k_flux']['sem']:.2g}")
        if e["k_slices"] is not None:
            line += f"  k_slices {e['k_slices']['mean']:.5g} +- {e['k_slices']['sem']:.2g}"
        line += (f"  k/k(eq.16) {e['k_ratio']['mean']:.4f} +- {e['k_ratio']['sem']:.2g}"
                 f"  (eq. 22: {e['theory']['k_ratio_eq22']:.4f})")
        out.write(line + "\n")


def _render(args) -> int:
    from .render import render

    print(render(args.file, args.out, args.frame, args.color, args.channel, args.animate,
                 args.fps))
    return 0


def _bench(args) -> int:
    from .bench import run_bench

    return run_bench(args)


def _add_cache_argument(parser):
    parser.add_argument(
        "--compile-cache", metavar="DIR|off", default=None,
        help="JAX's persistent compilation cache (default: $JAXDEM_COMPILE_CACHE, else "
             "~/.cache/jaxdem/xla; 'off': none): a repeated scene skips its compile")


def _parser():
    parser = _Parser(prog="jaxdem", description=__doc__.splitlines()[0].replace("``", ""))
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
    sim.add_argument("--neighbours", choices=NEIGHBOURS, default="auto",
                     help="partner search: all pairs (O(N) per event) or a cell grid (O(1); "
                          "the periodic box, channels, and the sheared box, whose strips of "
                          "cells move with the flow); auto: cells from N = 512 on (2048 "
                          "under shear; more in dilute gases)")
    sim.add_argument("--parallel-events", type=lanes_argument, default="auto", metavar="K|auto",
                     help="rounds of up to K events at once in one replica (the same "
                          "collisions; any scene with cells); 0: one event per loop "
                          "iteration; auto: 32 lanes for one replica on a device from "
                          "N = 16384 on (64 from 262144; more disks in dilute gases)")
    sim.add_argument("--cell-capacity", type=int, default=None, metavar="C",
                     help="disks per cell of the grid (default: the most an OK replica can "
                          "hold; a smaller one that overflows is grown and the chunk rerun)")
    sim.add_argument("--positions",
                     help="initial positions: CSV (x,y per line), .npy, or a GSD frame "
                          "(FILE.gsd: the last frame; FILE.gsd:K: frame K)")
    sim.add_argument("--diameter", type=float, default=1.0,
                     help="disk diameter in the units of --positions (default 1)")
    sim.add_argument("--bifo", type=_number_list("bifo"), default=(),
                     help="thermal channels by Biot-Fourier number, e.g. 0.01,0.1,1,10")
    sim.add_argument("--sigma", type=_number_list("sigma"), default=(),
                     help="thermal channels by time constant sigma (d/sqrt(psi)), e.g. 0,inf,2.5")
    sim.add_argument("--slices", type=int, default=None,
                     help="K >= 1 horizontal slices for the eq. 20 estimator (needs channels)")
    sim.add_argument("--gradient-axis", choices=GRADIENT_AXES, default="y",
                     help="direction of the fluid's temperature gradient: y (Hunt), x, or both "
                          "(each channel twice: the tensor k_yy, k_xy, k_xx, k_yx; JSON "
                          "conductivity[i].axis and .components)")
    sim.add_argument("--diffusion", action="store_true",
                     help="measure self-diffusion (MSD slope and Green-Kubo VACF integral)")
    sim.add_argument("--speed-bins", type=int, default=0,
                     help="bins of C/C_bar for the time between collisions vs speed (Fig. 6)")
    sim.add_argument("--restitution", type=float, default=1.0, metavar="E",
                     help="normal coefficient of restitution e in (0, 1] (1: elastic, Hunt)")
    sim.add_argument("--restitution-threshold", type=float, default=None, metavar="V",
                     help="normal impact speeds below V (in sqrt(psi_0)) collide elastically")
    sim.add_argument("--tc-model", type=float, default=None, metavar="TC",
                     help="TC model: a disk that collided less than TC (d/sqrt(psi_0)) ago "
                          "collides elastically")
    sim.add_argument("--roughness", type=float, default=-1.0, metavar="BETA",
                     help="tangential restitution beta in [-1, 1] (-1: smooth, Hunt; 1: "
                          "perfectly rough); rough disks carry angular velocities")
    sim.add_argument("--friction", type=float, default=None, metavar="MU",
                     help="Walton's law: Coulomb friction mu >= 0 (sliding contacts), with "
                          "--beta0 for sticking ones")
    sim.add_argument("--beta0", type=float, default=None,
                     help="Walton's tangential restitution of sticking contacts, in [-1, 1]")
    sim.add_argument("--inertia", type=float, default=0.5, metavar="Q",
                     help="q in the moment of inertia I = q m (d/2)^2, in (0, 1] (0.5: "
                          "uniform disk)")
    sim.add_argument("--spin-ratio", type=float, default=1.0, metavar="R",
                     help="rough disks' initial psi_rot/psi (1: equipartition)")
    sim.add_argument("--diameters", default=None, metavar="FILE_OR_SPEC",
                     help="per-disk diameters: binary:d1,d2,x1 (a fraction x1 of d1), "
                          "uniform:lo,hi, or a file with one diameter per line (.csv, .npy)")
    sim.add_argument("--masses", default="area", metavar="area|equal|FILE",
                     help="per-disk masses with --diameters: area (m = d^2, default), "
                          "equal, or a file")
    sim.add_argument("--stress", action="store_true",
                     help="the pressure tensor per component, kinetic + collisional (JSON key "
                          "stress: xx, yy, xy in m psi/d^2)")
    sim.add_argument("--nusselt", type=_number_list("nusselt"), default=None, metavar="A,B",
                     help="speed-dependent heat-transfer coefficient h(C)/h(C_bar) = "
                          "(2 + A (C/C_bar)^B)/(2 + A) (Ranz-Marshall: B = 0.5; A = inf: the "
                          "power law (C/C_bar)^B); needs --bifo/--sigma")
    sim.add_argument("--contact-conductance", type=_number_list("contact-conductance"),
                     default=None, metavar="X,P",
                     help="heat conducted between touching disks: each moves by "
                          "(1 - exp(-2 X s^P))/2 of their temperature difference, s the normal "
                          "impact speed over its mean (Hertz: P = -0.2); needs channels, no "
                          "--slices")
    sim.add_argument("--transport", action="store_true",
                     help="the gas's shear viscosity and thermal conductivity at rest "
                          "(Einstein-Helfand; JSON key transport, with the Enskog values)")
    sim.add_argument("--shear-rate", type=float, default=0.0, metavar="G",
                     help="simple shear u_x = G y by Lees-Edwards images, G in sqrt(psi_0)/d "
                          "(negative: the mirror image); needs --restitution < 1 / --roughness, "
                          "or --thermostat isokinetic (JSON keys stress, viscosity, shear)")
    sim.add_argument("--thermostat", choices=("isokinetic",), default=None,
                     help="sheared scenes: rescale the peculiar velocities to the initial psi "
                          "between chunks (exact inside each chunk)")
    sim.add_argument("--heat-capacity", type=float, default=None, metavar="C",
                     help="dissipation heating: the energy collisions lose heats the pair's "
                          "temperatures, C = m c Delta T/(m psi_0) (needs channels, restitution "
                          "< 1 and --shear-rate; JSON conductivity[].heating)")
    sim.add_argument("--profiles", type=int, default=0, metavar="BINS",
                     help="profiles in BINS bins of y: solid fraction, velocity, granular "
                          "temperature (JSON key profiles, profiles.csv); samples at fixed times")
    sim.add_argument("--walls", default="none",
                     metavar="flat|bumpy|bumpy:U|moving:U|vibrated:A:F|none",
                     help="a channel periodic in x between flat walls at y = 0 and y = L; "
                          "moving:U slides them at -U/2 and +U/2 along x (plane Couette, U in "
                          "sqrt(psi_0)); bumpy puts fixed disks on them (bumpy:U slides those); "
                          "vibrated:A:F makes the bottom one a floor y = A (1 + sin 2 pi F t) "
                          "(A in d, F in sqrt(psi_0)/d; a vibrated bed with --gravity); "
                          "JSON key walls")
    sim.add_argument("--wall-restitution", type=float, default=1.0, metavar="E",
                     help="normal restitution of wall contacts, in (0, 1]")
    sim.add_argument("--wall-roughness", type=float, default=None, metavar="B",
                     help="tangential restitution of wall contacts in [-1, 1] (-1: smooth; "
                          "default -1 for flat walls, 0 for moving ones)")
    sim.add_argument("--gravity", type=float, default=0.0, metavar="G",
                     help="gravity along -y, G = g d/psi_0 >= 0 (needs --walls: a bed on the "
                          "bottom wall; exact parabolic flights)")
    sim.add_argument("--wall-temperatures", type=_number_list("wall_temperatures"),
                     default=None, metavar="T0,T1",
                     help="thermal walls at T0 (y = 0) and T1 (y = L), in the fluid's Delta T "
                          "(0,1 matches Hunt's y/L fluid); needs --walls and channels")
    sim.add_argument("--wall-conductance", type=float, default=None, metavar="X",
                     help="fraction of a disk's temperature difference to the wall exchanged "
                          "per contact, in [0, 1] (default 1 with --wall-temperatures)")
    sim.add_argument("--biot", type=_number_list("biot"), default=None, metavar="BI,FS",
                     help="disks with internal conduction (two-node model): Bi = h A/K in "
                          "[0, inf], surface heat-capacity share FS in (0, 1); needs channels")
    sim.add_argument("--cooling", action="store_true",
                     help="homogeneous cooling: the series of psi, a2, collision rate and "
                          "pressure against tau and t, and the fitted cooling rate kappa")
    sim.add_argument("--target-sem", type=float, default=None,
                     help="stop when the relative sem of --target-quantity reaches this "
                          "(--collisions is then the maximum)")
    sim.add_argument("--target-quantity", default=None,
                     help="with --target-sem: mean_free_path (default), collision_frequency, "
                          "pressure or k_flux (first channel)")
    sim.add_argument("--devices", type=int, default=None,
                     help="split the replicas over this many devices (default and 0: all local "
                          "devices, on a CPU one per core; 1: one device)")
    sim.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                     help="distributed run (jax.distributed): the coordinator's address; "
                          "with --num-processes and --process-id (replicas split into blocks, "
                          "summary.json written by process 0)")
    sim.add_argument("--num-processes", type=int, default=None, metavar="P")
    sim.add_argument("--process-id", type=int, default=None, metavar="I")
    sim.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    sim.add_argument("--out", help="directory for summary.json, replicas.csv, "
                                   "diffusion_curves.csv and checkpoint.npz (checked first)")
    sim.add_argument("--force", action="store_true",
                     help="replace an earlier run's results in --out (default: refuse a "
                          "non-empty directory)")
    sim.add_argument("--checkpoint-every", type=float, default=None, metavar="SECONDS",
                     help="write --out/checkpoint.npz every SECONDS (always: on SIGINT/SIGTERM "
                          "and at the end); continue with jaxdem resume DIR")
    sim.add_argument("--trajectory", metavar="FILE.gsd", default=None,
                     help="write frames of one replica in GSD (HOOMD-blue; OVITO, freud)")
    sim.add_argument("--every", type=float, default=None, metavar="T",
                     help="collisions per particle between trajectory frames")
    sim.add_argument("--trajectory-replica", type=int, default=0,
                     help="the replica --trajectory writes (default 0)")
    sim.add_argument("--chunk-seconds", type=float, default=1.0, metavar="S",
                     help="wall time a chunk aims at (progress, interrupts and checkpoints come "
                          "between chunks; the chunk schedule decides a result's last bits)")
    sim.add_argument("--config", metavar="FILE.json", default=None,
                     help="take the run's flags from a summary.json (its provenance) or a JSON "
                          "object of flag names; flags given here override them")
    sim.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                     help="progress bar on stderr (default: when stderr is a terminal)")
    _add_cache_argument(sim)
    sim.set_defaults(func=_simulate)

    res = sub.add_parser("resume", help="continue an interrupted or checkpointed run")
    res.add_argument("dir", help="the run's output directory (with checkpoint.npz)")
    res.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    res.add_argument("--checkpoint-every", type=float, default=None, metavar="SECONDS")
    res.add_argument("--devices", type=int, default=None)
    res.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None)
    _add_cache_argument(res)
    res.set_defaults(func=_resume)

    bench = sub.add_parser("bench", help="collisions per second, jaxdem vs the NumPy reference")
    from .bench import add_bench_arguments

    add_bench_arguments(bench)
    _add_cache_argument(bench)
    bench.set_defaults(func=_bench)

    ren = sub.add_parser("render", help="draw a frame of a GSD trajectory (PNG) or all (GIF)")
    ren.add_argument("file", metavar="FILE.gsd")
    ren.add_argument("--frame", type=int, default=-1, help="frame index (default: the last)")
    ren.add_argument("--color", choices=("speed", "theta", "psi6"), default="speed",
                     help="colour disks by speed, a channel's theta, or |psi6|")
    ren.add_argument("--channel", type=int, default=0, help="thermal channel for --color theta")
    ren.add_argument("--animate", action="store_true", help="every frame, as a GIF")
    ren.add_argument("--fps", type=float, default=10.0)
    ren.add_argument("--out", help="output file (default: FILE.png or FILE.gif)")
    ren.set_defaults(func=_render)

    from .fit import add_fit_subcommand

    add_fit_subcommand(sub)
    parser.simulate = sim          # --config sets its defaults
    parser.subcommands = sub.choices   # name -> sub-parser (negative values, main)
    return parser


def _config_defaults(path) -> dict:
    """Flag values from ``--config FILE``: a summary.json (``provenance.arguments``)
    or a JSON object of ``jaxdem simulate`` flag names (dashes or underscores)."""
    import json

    try:
        with open(path, encoding="utf-8-sig") as fh:
            data = json.load(fh)
    except (OSError, ValueError) as exc:
        raise ValueError(f"config: cannot read {path!r} as JSON ({exc})") from None
    if isinstance(data, dict) and "provenance" in data:
        data = data["provenance"].get("arguments") or {}
    if not isinstance(data, dict):
        raise ValueError(f"config: {path!r} must hold a JSON object of flags")
    values = {}
    for key, value in data.items():
        name = key.lstrip("-").replace("-", "_")
        if name not in RUN_ARGUMENTS:
            raise ValueError(f"config: {path!r} names an unknown flag {key!r}")
        values[name] = _replayed(name, value)
    if values.get("target_sem") is None and values.get("target_quantity") == "mean_free_path":
        values.pop("target_quantity")     # recorded as the default before 2026-12-25
    return values


_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


def _negative_values_joined(parser, argv):
    """``--flag -1,0.5`` or ``--flag -1e-3`` as ``--flag=...``: argparse takes a value
    that starts with '-' for an option unless it looks like a plain negative number
    ('-1', '-.5'), so negative number lists and exponents got "expected one
    argument"."""
    takes_value = set()
    for sub in getattr(parser, "subcommands", {}).values():
        for action in sub._actions:
            if action.option_strings and action.nargs is None:
                takes_value.update(action.option_strings)
    out = []
    for token in argv:
        if out and out[-1] in takes_value and _NEGATIVE_VALUE.match(token):
            out[-1] = f"{out[-1]}={token}"
        else:
            out.append(token)
    return out


def _show_our_warnings_in_one_line():
    """jaxdem's own warnings (SlowSceneWarning) as one 'jaxdem: warning:' line on
    stderr, like its errors; every other warning as Python shows it."""
    import warnings

    from .scene import SlowSceneWarning

    shown = warnings.showwarning
    if getattr(shown, "_jaxdem", False):
        return

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, SlowSceneWarning):
            sys.stderr.write(f"jaxdem: warning: {message}\n")
        else:
            shown(message, category, filename, lineno, file, line)
    show._jaxdem = True
    warnings.showwarning = show


def main(argv=None) -> int:
    import warnings

    # NaN results (a flagged replica, an empty bin) are reported as null in the
    # JSON; NumPy's RuntimeWarnings about them would only clutter stderr.
    warnings.filterwarnings("ignore", category=RuntimeWarning, module="numpy")
    _show_our_warnings_in_one_line()
    parser = _parser()
    argv = _negative_values_joined(parser, sys.argv[1:] if argv is None else list(argv))
    args = parser.parse_args(argv)
    if getattr(args, "config", None):
        try:
            defaults = _config_defaults(args.config)
        except ValueError as exc:
            sys.stderr.write(f"jaxdem: error: {exc}\n")
            return 2
        parser.simulate.set_defaults(**defaults)
        args = parser.parse_args(argv)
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
