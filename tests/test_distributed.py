"""Two processes on 127.0.0.1 (``jax.distributed``, one CPU device each) split the
replica axis of one run; the gathered summary equals one process's with two devices,
and only process 0 writes ``summary.json``."""

import json
import os
import socket
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUN = ["simulate", "--n", "20", "--nu", "0.3", "--replicas", "4", "--collisions", "40",
       "--equilibrate", "5", "--seed", "3", "--stress", "--json", "--no-progress"]
#: numbers that depend on the run, not on the machine or the clock
COMPARED = ("mean_free_path", "collision_frequency", "pressure", "granular_temperature",
            "energy_drift", "status", "collisions_total", "stress")


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(devices):
    env = dict(os.environ, JAXDEM_AUTOCONFIG="0", JAX_PLATFORMS="cpu",
               XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _cli(args, env):
    return [sys.executable, "-c", "import sys; from jaxdem.cli import main; "
            "sys.exit(main(sys.argv[1:]))"] + args


def test_two_processes_give_the_single_process_summary(tmp_path):
    single = subprocess.run(_cli(RUN + ["--devices", "2"], None), env=_env(2),
                            capture_output=True, text=True, timeout=300)
    assert single.returncode == 0, single.stderr
    expected = json.loads(single.stdout)

    port = _free_port()
    outs = [tmp_path / f"p{i}" for i in range(2)]
    procs = [subprocess.Popen(
        _cli(RUN + ["--coordinator", f"127.0.0.1:{port}", "--num-processes", "2",
                    "--process-id", str(i), "--out", str(outs[i])], None),
        env=_env(1), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for i in range(2)]
    results = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, results):
        assert p.returncode == 0, err
    # stdout holds the summary and nothing else (Gloo's connection lines, printed by
    # the native library on file descriptor 1, used to come first), process 1's nothing
    got = json.loads(results[0][0])
    assert results[1][0] == ""
    assert (outs[0] / "summary.json").is_file()
    assert not (outs[1] / "summary.json").exists()      # written once, by process 0
    assert got["replicas"] == 4 and got["provenance"]["processes"] == 2
    for key in COMPARED:
        assert got[key] == expected[key], key


def test_distributed_flags_come_together():
    from jaxdem.distributed import initialize

    with pytest.raises(ValueError, match="together"):
        initialize("127.0.0.1:1", None, None)
    with pytest.raises(ValueError, match="process_id must be in"):
        initialize("127.0.0.1:1", 2, 5)
