#!/usr/bin/env python
"""Statistical error and bias of jaxdem's observables against wall-clock time (issue 6).

What is measured
----------------
For lambda (mean free path), Z (pressure), D (self-diffusion, (D_xx + D_yy)/2)
and k (slice-free conductivity k_flux at BiFo = 0.1 and 1) at nu = 0.1 and 0.3,
on a grid of run lengths (collisions per particle) and replica counts, in
float64 and float32:

* the statistical error: the standard error of the mean over replicas (relative);
* the deviation from a long float64 reference run of the same N (relative), which
  should be as large as the two standard errors combined unless a bias (float32,
  transients) shows;
* the finite-N bias: the long N = 64 reference against a long N = 256 reference;
* a "no warm-up" series (equilibrate = 0) for lambda and Z, which shows the
  initial-state transient: the mean free path counts only flights that began at a
  collision inside the measured window, so without warm-up it is biased low by
  O(1/collisions per particle), and Z carries the memory of the initial state.

Each observable is timed with the lean scene that measures it: lambda and Z with
a dynamics-only scene, k with a scene carrying the two thermal channels, D with a
``diffusion=True`` scene.  Wall-clock seconds are ``EnsembleResult.wall_seconds``
(equilibration + measurement, compilation excluded; compile times are in the CSV).
All grid runs equilibrate 20 collisions per particle (the thermal warm-up).

Outputs (``--out``, default results/): ``error_vs_runtime.csv`` (one row per run
and observable) and ``error_vs_runtime.png`` (log-log, relative error against
wall seconds), and a printed table of the time to reach 1 % and 0.1 % standard
error, from a least-squares fit of log(sem) against log(wall) per observable,
nu, dtype and replica count (the fitted exponent is printed: -1/2 is the
1/sqrt(t) law).

    python scripts/error_vs_runtime.py --quick    # < 3 min on 2 cores
    python scripts/error_vs_runtime.py            # full grid, ~5 min on 2 cores
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import os
import sys
import time

import numpy as np

import jaxdem as jd
from jaxdem import simulate
from jaxdem.stats import mean_sem

NUS = (0.1, 0.3)
BIFO = (0.1, 1.0)
DTYPES = ("float64", "float32")
EQUILIBRATE = 20.0
OBSERVABLES = ("lambda", "Z", "D", "k(BiFo=0.1)", "k(BiFo=1)")
KIND = {"lambda": "plain", "Z": "plain", "D": "diffusion", "k(BiFo=0.1)": "thermal",
        "k(BiFo=1)": "thermal"}

MODES = {
    "quick": dict(
        replicas=(4, 16),
        lengths={"plain": (25, 50, 100, 200, 400), "thermal": (25, 50, 100, 200, 400),
                 "diffusion": (50, 100, 200)},
        no_warmup=(5, 10, 25, 50, 100),
        reference={"plain": (32, 400), "thermal": (32, 400), "diffusion": (16, 300)},
        reference_large={"plain": (8, 100), "thermal": (8, 80), "diffusion": (8, 60)},
    ),
    "full": dict(
        replicas=(4, 16, 64),
        lengths={"plain": (25, 50, 100, 200, 400, 800, 1600),
                 "thermal": (25, 50, 100, 200, 400, 800, 1600),
                 "diffusion": (50, 100, 200, 400, 800)},
        no_warmup=(5, 10, 25, 50, 100, 200, 400, 800),
        reference={"plain": (128, 1600), "thermal": (128, 1600), "diffusion": (64, 800)},
        reference_large={"plain": (32, 400), "thermal": (32, 400), "diffusion": (16, 200)},
    ),
}

COLUMNS = ["series", "observable", "nu", "bifo", "dtype", "n", "replicas",
           "collisions_per_particle", "equilibrate", "wall_seconds", "measure_seconds",
           "compile_seconds", "collisions_total", "replicas_ok", "mean", "sem", "rel_sem", "ref_mean", "ref_sem",
           "rel_dev", "rel_dev_sigma", "ref_large_mean", "ref_large_sem", "rel_dev_large"]


def scene_for(kind, nu, dtype, n):
    if kind == "thermal":
        return jd.Scene(n, nu, dtype=dtype, bifo=BIFO)
    if kind == "diffusion":
        return jd.Scene(n, nu, dtype=dtype, diffusion=True)
    return jd.Scene(n, nu, dtype=dtype)


def measure(kind, nu, dtype, n, replicas, cpp, equilibrate, seed):
    """One ensemble run; returns run info and {observable: (mean, sem)}."""
    scene = scene_for(kind, nu, dtype, n)
    result = simulate(scene, replicas=replicas, collisions_per_particle=cpp,
                      equilibrate=equilibrate, seed=seed, progress=False)
    s = result.summary()
    values = {}
    if kind == "plain":
        values["lambda"] = s["mean_free_path"]
        values["Z"] = s["pressure"]
    elif kind == "thermal":
        for e in s["conductivity"]:
            values[f"k(BiFo={e['bifo']:g})"] = e["k_flux"]
    else:
        d = 0.5 * (result.per_replica["D_xx"] + result.per_replica["D_yy"])
        values["D"] = mean_sem(d, result.healthy)
    info = dict(kind=kind, nu=nu, dtype=dtype, n=n, replicas=replicas, collisions_per_particle=cpp,
                equilibrate=result.equilibrate, wall_seconds=result.wall_seconds,
                measure_seconds=getattr(result, "measure_seconds", math.nan),
                compile_seconds=result.compile_seconds, collisions_total=result.collisions_total,
                replicas_ok=int(np.sum(result.healthy)))
    return info, values


class Runner:
    def __init__(self, log=sys.stderr):
        self.seed = 1000
        self.log = log
        self.t0 = time.perf_counter()

    def __call__(self, kind, nu, dtype, n, replicas, cpp, equilibrate, series):
        self.seed += 1
        info, values = measure(kind, nu, dtype, n, replicas, cpp, equilibrate, self.seed)
        info["series"] = series
        print(f"[{time.perf_counter() - self.t0:7.1f} s] {series:<17s} {kind:<9s} nu={nu} {dtype} "
              f"N={n} R={replicas:<3d} c={cpp:<5g} wall {info['wall_seconds']:6.2f} s "
              f"(compile {info['compile_seconds']:.1f} s)", file=self.log, flush=True)
        return info, values


def run_all(mode, n, n_large, nus=NUS, dtypes=DTYPES, log=sys.stderr):
    cfg = MODES[mode]
    run = Runner(log)
    refs, refs_large, rows = {}, {}, []
    for nu in nus:
        for kind in ("plain", "thermal", "diffusion"):
            r, c = cfg["reference"][kind]
            info, refs[(kind, nu)] = run(kind, nu, "float64", n, r, c, EQUILIBRATE, "reference")
            rl, cl = cfg["reference_large"][kind]
            info_large, refs_large[(kind, nu)] = run(kind, nu, "float64", n_large, rl, cl,
                                                     EQUILIBRATE, "reference_large_n")
            for obs, q in refs[(kind, nu)].items():
                rows.append(_row(info, obs, q, None, refs_large[(kind, nu)][obs]))
                rows.append(_row(info_large, obs, refs_large[(kind, nu)][obs], None, None))
    for nu, dtype, kind in itertools.product(nus, dtypes, ("plain", "thermal", "diffusion")):
        for replicas, cpp in itertools.product(cfg["replicas"], cfg["lengths"][kind]):
            info, values = run(kind, nu, dtype, n, replicas, cpp, EQUILIBRATE, "grid")
            for obs, q in values.items():
                rows.append(_row(info, obs, q, refs[(kind, nu)][obs], refs_large[(kind, nu)][obs]))
    for nu in nus:
        for cpp in cfg["no_warmup"]:
            info, values = run("plain", nu, "float64", n, 16, cpp, 0.0, "no_warmup")
            for obs, q in values.items():
                rows.append(_row(info, obs, q, refs[("plain", nu)][obs],
                                 refs_large[("plain", nu)][obs]))
    return rows


def _row(info, obs, q, ref, ref_large):
    mean, sem = q["mean"], q["sem"]
    row = {k: info[k] for k in ("series", "nu", "dtype", "n", "replicas", "collisions_per_particle",
                                "equilibrate", "wall_seconds", "measure_seconds", "compile_seconds",
                                "collisions_total", "replicas_ok")}
    row.update(observable=obs, bifo=float(obs.split("=")[1].rstrip(")")) if obs.startswith("k") else "",
               mean=mean, sem=sem, rel_sem=abs(sem / mean) if mean else math.nan)
    row.update(ref_mean=math.nan, ref_sem=math.nan, rel_dev=math.nan, rel_dev_sigma=math.nan,
               ref_large_mean=math.nan, ref_large_sem=math.nan, rel_dev_large=math.nan)
    if ref is not None:
        row.update(ref_mean=ref["mean"], ref_sem=ref["sem"], rel_dev=mean / ref["mean"] - 1.0,
                   rel_dev_sigma=math.hypot(sem, ref["sem"]) / abs(ref["mean"]))
    if ref_large is not None:
        row.update(ref_large_mean=ref_large["mean"], ref_large_sem=ref_large["sem"],
                   rel_dev_large=mean / ref_large["mean"] - 1.0)
    return row


# --------------------------------------------------------------------------- analysis


def fit_scaling(rows):
    """log(rel_sem) = a + p log(wall) per (observable, nu, dtype, replicas) over the grid."""
    fits = {}
    grid = [r for r in rows if r["series"] == "grid" and np.isfinite(r["rel_sem"]) and r["rel_sem"] > 0]
    keys = sorted({(r["observable"], r["nu"], r["dtype"], r["replicas"]) for r in grid},
                  key=lambda k: (OBSERVABLES.index(k[0]), k[1], k[2], k[3]))
    for key in keys:
        sel = [r for r in grid if (r["observable"], r["nu"], r["dtype"], r["replicas"]) == key]
        if len(sel) < 2:
            continue
        x = np.log([r["wall_seconds"] for r in sel])
        y = np.log([r["rel_sem"] for r in sel])
        slope, intercept = np.polyfit(x, y, 1)
        # time to a target with the measured exponent, and with the exponent fixed at -1/2
        amp = float(np.exp(np.median(y + 0.5 * x)))   # rel_sem * sqrt(wall)
        fits[key] = dict(slope=float(slope), intercept=float(intercept), amp=amp,
                         t1=(amp / 0.01) ** 2, t01=(amp / 0.001) ** 2, points=len(sel))
    return fits


def finite_n_bias(rows):
    out = {}
    for r in rows:
        if r["series"] == "reference" and np.isfinite(r["rel_dev_large"]):
            sigma = math.hypot(r["sem"], r["ref_large_sem"]) / abs(r["ref_large_mean"])
            out[(r["observable"], r["nu"])] = (r["mean"] / r["ref_large_mean"] - 1.0, sigma)
    return out


def report(rows, fits, bias, n, n_large, machine, seconds):
    lines = [f"Machine: {machine}.  Total run time {seconds:.0f} s.",
             f"N = {n} disks (finite-N reference N = {n_large}); every run equilibrates "
             f"{EQUILIBRATE:g} collisions/particle; wall = equilibration + measurement.", "",
             "Time to a relative standard error of 1 % (0.1 %), fitted sem = A t^p per replica count:",
             "", "| observable | nu | dtype | R | exponent p | t(1 %) [s] | t(0.1 %) [s] |",
             "|---|---|---|---|---|---|---|"]
    for (obs, nu, dtype, reps), f in fits.items():
        lines.append(f"| {obs} | {nu} | {dtype} | {reps} | {f['slope']:+.2f} | {_t(f['t1'])} | "
                     f"{_t(f['t01'])} |")
    lines += ["", "Best replica count (sem = A t^-1/2, A the median of sem sqrt(t) over the grid):", ""]
    for obs, nu, dtype in itertools.product(OBSERVABLES, NUS, DTYPES):
        cand = [(f["t1"], f["t01"], reps) for (o, v, d, reps), f in fits.items()
                if (o, v, d) == (obs, nu, dtype)]
        if not cand:
            continue
        t1, t01, reps = min(cand)
        lines.append(f"  to reach 1 % (0.1 %) standard error on {obs} at nu = {nu} takes {_t(t1)} s "
                     f"({_t(t01)} s) on this machine with {reps} replicas of {n} disks ({dtype})")
    lines += ["", f"Finite-N bias (N = {n} reference against N = {n_large}), relative:", ""]
    for (obs, nu), (b, s) in sorted(bias.items(), key=lambda kv: (OBSERVABLES.index(kv[0][0]), kv[0][1])):
        f = fits.get((obs, nu, "float64", max(r for (o, v, d, r) in fits if (o, v, d) == (obs, nu, "float64"))))
        cross = f"; sem reaches it after ~{_t((f['amp'] / abs(b)) ** 2)} s" if f and abs(b) > 2 * s else ""
        lines.append(f"  {obs:<12s} nu = {nu}: {100 * b:+.3f} % +- {100 * s:.3f} %{cross}")
    lines += ["", "float32 against the float64 reference (longest grid runs), deviation / combined sem:", ""]
    for obs, nu in itertools.product(OBSERVABLES, NUS):
        sel = [r for r in rows if r["series"] == "grid" and r["observable"] == obs and r["nu"] == nu
               and r["dtype"] == "float32"]
        if not sel:
            continue
        longest = max(r["collisions_per_particle"] * r["replicas"] for r in sel)
        top = [r for r in sel if r["collisions_per_particle"] * r["replicas"] == longest]
        zs = [r["rel_dev"] / r["rel_dev_sigma"] for r in top]
        lines.append(f"  {obs:<12s} nu = {nu}: {100 * top[0]['rel_dev']:+.3f} % ({zs[0]:+.1f} sigma)")
    lines += ["", "No warm-up (equilibrate = 0, float64, 16 replicas), deviation from the reference:", ""]
    for obs, nu in itertools.product(("lambda", "Z"), NUS):
        sel = [r for r in rows if r["series"] == "no_warmup" and r["observable"] == obs and r["nu"] == nu]
        cells = ", ".join(f"c={r['collisions_per_particle']:g}: {100 * r['rel_dev']:+.2f}+-"
                          f"{100 * r['rel_dev_sigma']:.2f} %" for r in sel)
        lines.append(f"  {obs:<6s} nu = {nu}: {cells}")
    return "\n".join(lines)


def _t(seconds):
    if not np.isfinite(seconds):
        return "nan"
    return f"{seconds:.3g}"


def plot(rows, fits, bias, path, n, n_large):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    reps_all = sorted({r["replicas"] for r in rows if r["series"] == "grid"})
    colors = dict(zip(reps_all, ("tab:blue", "tab:orange", "tab:green", "tab:red")))
    fig, axes = plt.subplots(len(OBSERVABLES), len(NUS), figsize=(10, 3.0 * len(OBSERVABLES)),
                             sharex=True, squeeze=False)
    for i, obs in enumerate(OBSERVABLES):
        for j, nu in enumerate(NUS):
            ax = axes[i, j]
            sel = [r for r in rows if r["observable"] == obs and r["nu"] == nu]
            walls = [r["wall_seconds"] for r in sel if r["series"] == "grid"]
            for dtype, reps in itertools.product(DTYPES, reps_all):
                pts = sorted((r for r in sel if r["series"] == "grid" and r["dtype"] == dtype
                              and r["replicas"] == reps), key=lambda r: r["wall_seconds"])
                if not pts:
                    continue
                w = [r["wall_seconds"] for r in pts]
                style = dict(color=colors[reps], ms=5)
                if dtype == "float64":
                    ax.plot(w, [r["rel_sem"] for r in pts], "o-", label=f"sem, R={reps}, f64", **style)
                    ax.plot(w, [abs(r["rel_dev"]) for r in pts], "x", alpha=0.8, **style)
                else:
                    ax.plot(w, [r["rel_sem"] for r in pts], "s--", mfc="none",
                            label=f"sem, R={reps}, f32", **style)
                    ax.plot(w, [abs(r["rel_dev"]) for r in pts], "+", alpha=0.8, **style)
            nw = sorted((r for r in sel if r["series"] == "no_warmup"), key=lambda r: r["wall_seconds"])
            if nw:
                ax.plot([r["wall_seconds"] for r in nw], [abs(r["rel_dev"]) for r in nw], "kD:",
                        ms=4, label="|dev|, no warm-up (R=16)")
            if walls:
                grid_t = np.logspace(np.log10(min(walls)), np.log10(max(walls)), 20)
                amps = [f["amp"] for (o, v, d, r), f in fits.items() if (o, v, d) == (obs, nu, "float64")]
                if amps:
                    ax.plot(grid_t, np.median(amps) * grid_t**-0.5, "k:", lw=1, label="t^-1/2")
            if (obs, nu) in bias:
                b, s = bias[(obs, nu)]
                if abs(b) > 2 * s:   # resolved
                    ax.axhline(abs(b), color="crimson", ls="--", lw=1.2,
                               label=f"finite-N bias N={n} vs {n_large}")
                    ax.axhspan(abs(b) - s, abs(b) + s, color="crimson", alpha=0.08)
                else:                # only an upper bound
                    ax.axhline(abs(b) + 2 * s, color="crimson", ls=":", lw=1.2,
                               label="finite-N bias: 2-sigma upper bound")
            ref = [r for r in sel if r["series"] == "reference"]
            if ref:
                ax.axhline(ref[0]["rel_sem"], color="gray", ls=":", lw=1, label="reference sem")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(f"{obs}, nu = {nu}", fontsize=10)
            ax.grid(alpha=0.3, which="both")
            if j == 0:
                ax.set_ylabel("relative error")
            if i == len(OBSERVABLES) - 1:
                ax.set_xlabel("wall-clock seconds (2-core CPU)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    extra = [plt.Line2D([], [], color="gray", marker="x", ls="none", label="|dev| from reference, f64"),
             plt.Line2D([], [], color="gray", marker="+", ls="none", label="|dev| from reference, f32")]
    fig.legend(handles + extra, labels + [h.get_label() for h in extra], loc="lower center",
               ncol=4, fontsize=8, frameon=False)
    fig.suptitle(f"jaxdem: relative standard error (lines) and deviation from a long reference "
                 f"(markers) vs run time, N = {n}", fontsize=11)
    fig.tight_layout(rect=(0, 0.06, 1, 0.98))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description="error against run time for lambda, Z, D, k")
    parser.add_argument("--quick", action="store_true", help="small grid (< 3 min)")
    parser.add_argument("--out", default="results", help="output directory (default results/)")
    parser.add_argument("--n", type=int, default=64, help="disks per replica (default 64)")
    parser.add_argument("--n-large", type=int, default=256, help="finite-N reference (default 256)")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    rows = run_all("quick" if args.quick else "full", args.n, args.n_large)
    seconds = time.perf_counter() - t0
    os.makedirs(args.out, exist_ok=True)
    csv_path = os.path.join(args.out, "error_vs_runtime.csv")
    with open(csv_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: (repr(float(v)) if isinstance(v, (float, np.floating)) else v)
                             for k, v in r.items() if k in COLUMNS})
    fits = fit_scaling(rows)
    bias = finite_n_bias(rows)
    plot(rows, fits, bias, os.path.join(args.out, "error_vs_runtime.png"), args.n, args.n_large)
    from jaxdem.bench import machine_description

    text = report(rows, fits, bias, args.n, args.n_large, machine_description(), seconds)
    with open(os.path.join(args.out, "error_vs_runtime.md"), "w") as fh:
        fh.write(f"# jaxdem error against run time ({'quick' if args.quick else 'full'} mode)\n\n"
                 + text + "\n")
    print(text)
    print(f"wrote {csv_path}, error_vs_runtime.png and error_vs_runtime.md ({seconds:.0f} s)",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
