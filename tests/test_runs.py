"""Runs that survive: the defects of issue 16 (each test failed before the fix), checkpoints
and resume (bit for bit), interrupts, provenance and --config, atomic outputs."""

import json
import math
import os
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

import jaxdem as jd
import jaxdem.driver as driver_module
from jaxdem.cli import main

#: summary keys that measure the machine, not the physics
TIMING = {"wall_seconds", "compile_seconds", "collisions_per_second", "measure_seconds",
          "provenance", "checkpoint", "files"}


def _physics(summary):
    return {k: v for k, v in summary.items() if k not in TIMING}


def _run_cli(argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:       # argparse's own errors (one line, status 2)
        rc = exc.code
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def _no_compile(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("compiled before validating input")
    monkeypatch.setattr(driver_module, "compile_ensemble", refuse)


# --------------------------------------------------------------------------- defect 1


def test_dilute_box_is_not_an_event_budget_failure(capsys):
    """nu = 1e-5, N = 16: a free flight crosses ~50 half boxes; the budget follows the box."""
    rc, out, err = _run_cli(["simulate", "--n", "16", "--nu", "1e-5", "--replicas", "2",
                             "--collisions", "10", "--equilibrate", "0", "--json"], capsys)
    summary = json.loads(out)
    assert rc == 0 and summary["status"] == {"ok": 2}, (summary["status"], err)
    assert summary["mean_free_path"]["mean"] > 1000


def test_a_slow_scenes_chunk_holds_about_the_events_of_a_dense_one():
    """A chunk of --n 16 --nu 1e-8 (~5.5e3 events per collision) got 2e5 collisions,
    ~1e9 events, before anything could interrupt or report it.  Its chunk now holds
    about the events of a dense chunk of the same row length (the dense constant
    scaled by Scene.events_per_collision / DENSE_EVENTS); dense scenes keep theirs."""
    slow, dense = jd.Scene(16, 1e-8), jd.Scene(16, 0.3)
    assert slow.events_per_collision > 1000 and dense.events_per_collision < 2
    chunk = lambda scene: driver_module.chunk_size(scene, replicas=1)
    ratio = slow.events_per_collision / driver_module.DENSE_EVENTS
    assert chunk(slow) * ratio == pytest.approx(chunk(dense), rel=0.01)
    assert chunk(jd.Scene(64, 0.01)) == chunk(jd.Scene(64, 0.6))   # estimates 3.8 and 1.1


def test_no_healthy_replica_exits_non_zero_with_one_line(capsys, monkeypatch):
    monkeypatch.setattr(driver_module, "event_budget", lambda n, scene: 3)
    rc, out, err = _run_cli(["simulate", "--n", "16", "--nu", "0.2", "--replicas", "2",
                             "--collisions", "5", "--json"], capsys)
    assert rc == 3
    assert json.loads(out)["status"] == {"ok": 0, "event_budget": 2}
    assert err.count("\n") == 1 and "no healthy replica" in err and "Traceback" not in err


# --------------------------------------------------------------------------- defects 2, 3


def test_out_is_checked_before_compiling(tmp_path, capsys, monkeypatch):
    _no_compile(monkeypatch)
    a_file = tmp_path / "file"
    a_file.write_text("x")
    blocked = tmp_path / "blocked"
    (blocked / "replicas.csv").mkdir(parents=True)
    for target, fragment in ((a_file, "is a file"), (blocked, "not empty")):
        rc, out, err = _run_cli(["simulate", "--n", "16", "--replicas", "2", "--collisions", "5",
                                 "--out", str(target)], capsys)
        assert rc == 2 and err.startswith("jaxdem: error: out:") and fragment in err, err
    rc, out, err = _run_cli(["simulate", "--n", "16", "--replicas", "2", "--collisions", "5",
                             "--out", str(blocked), "--force"], capsys)
    assert rc == 2 and "is a directory where a result file goes" in err


def test_outputs_are_one_set_refused_when_not_empty_and_replaced_with_force(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["simulate", "--n", "16", "--replicas", "2", "--collisions", "20", "--out", str(out)]
    assert _run_cli(args + ["--diffusion", "--json"], capsys)[0] == 0
    first = json.loads((out / "summary.json").read_text())
    assert (out / "diffusion_curves.csv").exists()
    assert jd.outputs.verify_set(str(out), first["files"]) == []
    assert _run_cli(args, capsys)[0] == 2                        # not empty: refused
    assert _run_cli(args + ["--force"], capsys)[0] == 0          # replaced, stale files gone
    second = json.loads((out / "summary.json").read_text())
    assert second["provenance"]["run_id"] != first["provenance"]["run_id"]
    assert not (out / "diffusion_curves.csv").exists()
    assert sorted(os.listdir(out)) == ["checkpoint.npz", "replicas.csv", "summary.json"]


def test_a_full_disk_leaves_the_earlier_set_whole(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    args = ["simulate", "--n", "16", "--replicas", "2", "--collisions", "20", "--out", str(out),
            "--json"]
    assert _run_cli(args, capsys)[0] == 0
    before = {n: (out / n).read_bytes() for n in ("summary.json", "replicas.csv")}
    real = os.replace

    def full(src, dst):
        if os.path.basename(dst) == "summary.json":
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(jd.outputs.os, "replace", full)
    rc, stdout, err = _run_cli(args + ["--force"], capsys)
    assert rc == 2 and "No space left on device" in err and "Traceback" not in err
    assert json.loads(stdout)["status"] == {"ok": 2}              # the result still printed
    assert (out / "summary.json").read_bytes() == before["summary.json"]   # never truncated
    assert not [n for n in os.listdir(out) if n.startswith(".jaxdem-staging")]


# --------------------------------------------------------------------------- defect 4


@pytest.mark.parametrize("argv,fragment", [
    (["--collisions", "1e308"], "must be at most"),
    (["--equilibrate", "1e308"], "must be at most"),
    (["--collisions", "1e12", "--n", "16"], "int32"),
    (["--speed-bins", "1000000000"], "memory:"),
    (["--replicas", "1000000000"], "memory:"),
    (["--n", "10000000"], "memory:"),
])
def test_huge_values_are_refused_before_allocating(argv, fragment, capsys, monkeypatch):
    _no_compile(monkeypatch)
    monkeypatch.setattr(driver_module, "initial_ensemble", lambda *a, **k: pytest.fail("allocated"))
    rc, out, err = _run_cli(["simulate", "--nu", "0.3"] + argv, capsys)
    assert rc == 2 and fragment in err and err.count("\n") == 1, err


def test_huge_correlator_refused_in_python():
    with pytest.raises(ValueError, match="memory: .*diffusion"):
        jd.simulate(jd.Scene(64, 0.3, diffusion=True, diffusion_lags=10**8), replicas=4)


def test_position_check_is_linear(tmp_path):
    """10^5 disks on a jittered lattice: checked with a cell grid, no N x N array."""
    scene = jd.Scene(100_000, 0.5)
    rng = np.random.default_rng(0)
    pos = jd.initial.lattice_positions(scene.n_disks, scene.box_length, rng)
    t0 = time.perf_counter()
    jd.initial.validate_positions(pos, scene.box_length, scene.tolerance)
    assert time.perf_counter() - t0 < 20
    pos[7] = pos[8] + np.array([0.3, 0.0])
    with pytest.raises(ValueError, match="disks 7 and 8|disks 8 and 7|overlap"):
        jd.initial.validate_positions(np.mod(pos, scene.box_length), scene.box_length)


# --------------------------------------------------------------------------- defects 5, 6


def test_negative_zero_sigma_is_zero(capsys):
    rc, out, _ = _run_cli(["simulate", "--n", "16", "--replicas", "2", "--collisions", "10",
                           "--sigma", "-0", "--json"], capsys)
    k = json.loads(out)["conductivity"][0]["k_flux"]
    assert rc == 0 and k["mean"] == 0.0 and k["n"] == 2      # sigma = 0: isothermal disks


def test_touching_disks_read_from_csv_are_not_an_overlap(tmp_path, capsys):
    """Rows of disks at spacing exactly 1 (one pair at 1 - 1e-12) in an 8 x 8 box:
    touching, not overlapping (the check uses the engine's tolerance)."""
    side = 8
    grid = np.array([[x + 0.5, 2 * y + 0.5] for x in range(side) for y in range(side // 2)],
                    float)
    path = tmp_path / "grid.csv"
    grid[1, 0] -= 1e-12
    np.savetxt(path, grid, delimiter=",", fmt="%.17g")
    n = len(grid)
    nu = n * math.pi / (4 * side**2)
    assert jd.initial.closest_pair(grid, side)[0] < 1.0                   # touching to round-off
    rc, out, err = _run_cli(["simulate", "--n", str(n), "--nu", repr(nu),
                             "--replicas", "2", "--collisions", "5", "--positions", str(path),
                             "--json"], capsys)
    assert rc == 0, err


# --------------------------------------------------------------------------- defect 7


@pytest.mark.parametrize("make,fragment", [
    (lambda: jd.Scene(16, 0.3, bifo="12"), "bifo"),
    (lambda: jd.Scene(16, 0.3, diffusion="no"), "diffusion"),
    (lambda: jd.Scene(16, 0.3, bifo=None), "bifo"),
    (lambda: jd.Scene(16, 0.3, slices=None), "slices"),
    (lambda: jd.Scene(16, "0.3"), "solid_fraction"),
    (lambda: jd.Scene(16, 0.3, diffusion=True, fit_window=(50, 60)), "fit_window"),
    (lambda: jd.simulate(jd.Scene(16, 0.3), replicas=2, devices="x"), "devices"),
    (lambda: jd.simulate(jd.Scene(16, 0.3), collisions_per_particle=True), "collisions"),
    (lambda: jd.simulate(jd.Scene(16, 0.3), replicas=None), "replicas"),
    (lambda: jd.simulate(jd.Scene(16, 0.3), seed=None), "seed"),
    (lambda: jd.simulate(jd.Scene(16, 0.3), seed="a"), "seed"),
    (lambda: jd.simulate("scene"), "scene"),
    # sample_interval=1e-300 ended "OK" with NaN values; 1e300 ran ~2^31 events a sample
    (lambda: jd.simulate(jd.Scene(16, 0.3, diffusion=True, sample_interval=1e-300),
                         replicas=2, collisions_per_particle=5),
     "sample_interval = 1e-300 d/sqrt.psi. is too short for collisions = 5"),
    (lambda: jd.simulate(jd.Scene(16, 0.3, diffusion=True, sample_interval=1e300),
                         replicas=2, collisions_per_particle=5),
     "sample_interval = 1e.300 d/sqrt.psi. is too long for n_disks = 16"),
])
def test_python_api_refuses_nonsense_with_a_value_error_naming_it(make, fragment):
    with pytest.raises(ValueError, match=fragment):
        make()


# --------------------------------------------------------------------------- defect 8


def test_cli_minor_defects(capsys, tmp_path, monkeypatch):
    rc, _, err = _run_cli(["simulate", "--rep", "2"], capsys)
    assert rc == 2 and "unrecognized arguments" in err             # no abbreviations
    _no_compile(monkeypatch)
    rc, _, err = _run_cli(["simulate", "--diameter", "2"], capsys)
    assert rc == 2 and "diameter" in err and "--positions" in err
    rc, _, err = _run_cli(["simulate", "--devices", "99", "--replicas", "2"], capsys)
    assert rc == 2 and "devices = 99" in err


def test_fit_input_errors_name_the_input(tmp_path, capsys):
    junk = tmp_path / "junk.csv"
    junk.write_bytes(bytes(range(256)) * 4)
    bom = tmp_path / "bom.csv"
    bom.write_bytes("\ufeffx,y,yerr\n0.1,1,0.1\n0.2,1.1,0.1\n0.3,1.2,0.1\n0.4,1.3,0.1\n"
                    .encode("utf-8"))
    huge = tmp_path / "huge.csv"
    huge.write_text("x,y,yerr\n0.1,1e308,0.1\n0.2,1.1,0.1\n0.3,1.2,0.1\n0.4,1.3,0.1\n")
    rc, _, err = _run_cli(["fit", "--input", str(junk), "--model", "diffusion_pade"], capsys)
    assert rc == 2 and str(junk) in err and "not a text CSV" in err
    rc, _, err = _run_cli(["fit", "--input", str(bom), "--model", "diffusion_pade"], capsys)
    assert rc in (0, 1) and err == ""                              # the BOM header is read
    rc, _, err = _run_cli(["fit", "--input", str(huge), "--model", "diffusion_pade"], capsys)
    assert rc == 2 and "y:" in err and "overflow" in err


def test_bench_accepts_devices_zero(capsys):
    rc, out, err = _run_cli(["bench", "--n", "16", "--nu", "0.3", "--replicas", "2",
                             "--collisions", "2", "--reference-collisions", "20", "--devices",
                             "0", "--json"], capsys)
    assert rc == 0 and json.loads(out.splitlines()[-1])["n"] == 16
    row = json.loads(out.splitlines()[-1])
    assert row["reference_collisions_per_second"] > 0            # N <= 1024: on by default
    assert row["parallel_events"] == 0 and row["events_per_round"] is None


def test_bench_reference_can_be_switched_off(capsys, monkeypatch):
    """--no-reference skips the O(N^2) NumPy reference (large N); --reference forces it."""
    import jaxdem.bench

    calls = []
    monkeypatch.setattr(jaxdem.bench, "_reference_rate", lambda *a: calls.append(a) or 1.0)
    base = ["bench", "--n", "16", "--nu", "0.3", "--replicas", "2", "--collisions", "2",
            "--json"]
    rc, out, _ = _run_cli(base + ["--no-reference"], capsys)
    row = json.loads(out.splitlines()[-1])
    assert rc == 0 and row["reference_collisions_per_second"] is None and not calls
    rc, out, _ = _run_cli(base + ["--reference"], capsys)
    assert rc == 0 and len(calls) == 1
    assert not jaxdem.bench._wants_reference(type("A", (), {"reference": None})(), 2048, False)


# --------------------------------------------------------------------------- resume


SCENES = {
    "dynamics": jd.Scene(32, 0.3),
    "thermal": jd.Scene(24, 0.3, bifo=(0.1, 1.0), sigma=(math.inf,), slices=2),
    "diffusion": jd.Scene(24, 0.3, diffusion=True, diffusion_lags=41),
    "speed bins": jd.Scene(24, 0.3, speed_bins=5),
    "float32": jd.Scene(32, 0.4, dtype="float32"),
}


@pytest.mark.parametrize("name", list(SCENES))
def test_a_run_split_at_any_chunk_and_resumed_is_the_run_done_in_one_go(name, tmp_path):
    scene = SCENES[name]
    kw = dict(replicas=3, collisions_per_particle=40, equilibrate=25, seed=2,
              chunk_seconds=0.001, progress=False)
    whole = jd.simulate(scene, **kw)
    chunks = whole.provenance["chunks"]
    assert chunks >= 4
    reference = _physics(whole.summary())
    for split in sorted({1, chunks // 2, chunks - 1}):
        path = tmp_path / f"ck{split}.npz"
        first = jd.simulate(scene, **kw, checkpoint=path, stop_after_chunks=split)
        assert first.partial and first.summary()["partial"]
        resumed = jd.simulate(resume=path, checkpoint=path)
        assert not resumed.partial
        assert _physics(resumed.summary()) == reference, (name, split)
        for x, y in zip(jax.tree_util.tree_leaves(whole.final_state),
                        jax.tree_util.tree_leaves(resumed.final_state)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(ValueError, match="already complete"):
        jd.simulate(resume=path)


def test_a_sheared_cell_run_resumes_and_refuses_a_lab_fixed_grid(tmp_path):
    """A sheared run with cells split at a chunk and resumed is the run done in one go
    (the strips' labels ride in the state); a checkpoint without the grid's frame (an
    older jaxdem's, whose lab-fixed labels would not fit) is refused in one line."""
    scene = jd.Scene(150, 0.3, shear_rate=0.5, restitution=0.9, neighbours="cells")
    kw = dict(replicas=2, collisions_per_particle=12, equilibrate=4, seed=1,
              chunk_seconds=0.001, progress=False)
    whole = jd.simulate(scene, **kw)
    path = tmp_path / "ck.npz"
    jd.simulate(scene, **kw, checkpoint=path, stop_after_chunks=2)
    resumed = jd.simulate(resume=path)
    assert _physics(resumed.summary()) == _physics(whole.summary())
    arrays = dict(np.load(path))
    meta = json.loads(arrays["meta"].tobytes())
    assert meta.pop("sheared_grid") == jd.cells.SHEARED_GRID
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    old = tmp_path / "old.npz"
    np.savez(old, **arrays)
    with pytest.raises(ValueError, match="fixed in the lab"):
        jd.simulate(resume=old)


def test_resume_refuses_another_scene_and_junk(tmp_path):
    path = tmp_path / "ck.npz"
    jd.simulate(jd.Scene(16, 0.3), replicas=2, collisions_per_particle=20, checkpoint=path,
                stop_after_chunks=1, chunk_seconds=0.001)
    with pytest.raises(ValueError, match="another scene"):
        jd.simulate(jd.Scene(16, 0.31), resume=path)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="resume: cannot read checkpoint"):
        jd.simulate(resume=junk)


def test_sigint_writes_a_checkpoint_and_a_partial_summary_then_resume_completes(
        tmp_path, fast_compile_env):
    """A real SIGINT to a real run; the resumed run equals the run done in one go.
    The signal goes as soon as the measure phase's progress bar shows (a run sent it
    a fixed time after its first output finished first on a fast host, and the
    signal then hit the compiles after the run)."""
    out, whole = tmp_path / "run", tmp_path / "whole"
    args = ["--n", "32", "--nu", "0.5", "--replicas", "8", "--collisions", "20000",
            "--equilibrate", "20", "--chunk-seconds", "0.02", "--json"]
    env = dict(fast_compile_env, PYTHONUNBUFFERED="1")     # all three compile alike
    cmd = [sys.executable, "-m", "jaxdem.cli", "simulate"] + args
    proc = subprocess.Popen(cmd + ["--out", str(out), "--progress"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    deadline, shown = time.time() + 120, ""
    while time.time() < deadline and "measure [" not in shown:    # the measure phase began
        char = proc.stderr.read(1)
        if not char:
            break
        shown = shown[-16:] + char
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert "measure [" in shown, shown
    assert proc.returncode == 130, stderr[-2000:]
    assert "interrupted (SIGINT)" in stderr and "jaxdem resume" in stderr
    assert "Traceback" not in stderr
    partial = json.loads((out / "summary.json").read_text())
    assert partial["partial"] is True and partial["interrupted"] == "SIGINT"
    assert (out / "checkpoint.npz").exists()
    resumed = subprocess.run([sys.executable, "-m", "jaxdem.cli", "resume", str(out), "--json"],
                             capture_output=True, text=True, env=env, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    one_go = subprocess.run(cmd + ["--out", str(whole)], capture_output=True, text=True,
                            env=env, timeout=300)
    a, b = json.loads(resumed.stdout), json.loads(one_go.stdout)
    assert _physics(a) == _physics(b)
    assert a["provenance"]["interruptions"] == ["SIGINT"] and a["provenance"]["resumed"] == 1


def test_summary_records_provenance_and_config_repeats_the_run(tmp_path, capsys):
    out = tmp_path / "run"
    rc, stdout, _ = _run_cli(["simulate", "--n", "16", "--nu", "0.25", "--replicas", "3",
                              "--collisions", "30", "--seed", "7", "--bifo", "0.5",
                              "--sigma", "0,inf", "--out", str(out), "--json"], capsys)
    first = json.loads(stdout)
    prov = first["provenance"]
    for key in ("jaxdem_version", "jax_version", "command_line", "scene", "settings",
                "arguments", "devices", "run_id"):
        assert key in prov, key
    assert prov["scene"]["bifo"] == [0.5] and prov["settings"]["seed"] == 7
    # the scene records "auto"; resolved says what ran (16 disks: all pairs, one event
    # per iteration, pair horizons in a box under 8 free paths across)
    assert prov["scene"]["neighbours"] == "auto"
    assert prov["resolved"] == {"neighbours": "all-pairs", "horizons": "pair",
                                "parallel_events": 0}
    # JSON has no inf: the arguments record it as "inf" (the summary's own numbers
    # write it as null), so that --config gives the run its sigma = inf channel back
    assert prov["arguments"]["sigma"] == [0.0, "inf"]
    rc, stdout, _ = _run_cli(["simulate", "--config", str(out / "summary.json"), "--json"],
                             capsys)
    assert rc == 0 and _physics(json.loads(stdout)) == _physics(first)
    # a summary written before that recorded [0.0, null]: read back as inf
    old = json.loads((out / "summary.json").read_text())
    old["provenance"]["arguments"]["sigma"] = [0.0, None]
    (tmp_path / "old.json").write_text(json.dumps(old))
    rc, stdout, _ = _run_cli(["simulate", "--config", str(tmp_path / "old.json"), "--json"],
                             capsys)
    assert rc == 0 and _physics(json.loads(stdout)) == _physics(first)
    rc, stdout, _ = _run_cli(["simulate", "--config", str(out / "summary.json"), "--seed", "8",
                              "--json"], capsys)
    assert json.loads(stdout)["seed"] == 8                        # flags override the file


def test_a_run_compiles_only_the_chunks_its_phases_use(monkeypatch):
    """A sampled scene with no equilibration runs only the sampled chunk, so only that
    one is compiled; with equilibration the plain chunk is compiled too."""
    from jaxdem import driver

    compiled = []
    real = driver.compile_ensemble

    def counting(scene, state, sampled=False, devices=None):
        compiled.append(sampled)
        return real(scene, state, sampled=sampled, devices=devices)

    monkeypatch.setattr(driver, "compile_ensemble", counting)
    scene = jd.Scene(16, 0.3, diffusion=True, diffusion_lags=5, diffusion_origins=2)
    result = jd.simulate(scene, replicas=2, collisions_per_particle=5, equilibrate=0, seed=1)
    assert compiled == [True] and np.all(np.asarray(result.status) == 0)
    compiled.clear()
    result = jd.simulate(scene, replicas=2, collisions_per_particle=5, equilibrate=2, seed=1)
    assert compiled == [False, True] and np.all(np.asarray(result.status) == 0)
