"""The quick reproduction of Hunt (1997) runs end to end and writes finite outputs."""

import csv
import json
import math
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUTPUTS = ["fig2_mean_free_path", "fig3_msd", "fig4_diffusion", "fig5_conductivity",
           "fig6_flight_time"]


def test_quick_reproduction_writes_finite_figures_and_tables(tmp_path, fast_compile_env):
    proc = subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "reproduce_hunt1997.py"), "--quick",
         "--out", str(tmp_path)], capture_output=True, text=True, timeout=900,
        env=fast_compile_env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in OUTPUTS:
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000
        rows = list(csv.DictReader(open(tmp_path / f"{name}.csv")))
        assert rows, name
        for row in rows:
            for key, value in row.items():
                if key.endswith("_sem") and value in ("nan", ""):
                    continue  # a bin or lag without replicas to spread over
                assert math.isfinite(float(value)), (name, key, value)
    cells = list(csv.DictReader(open(tmp_path / "cells.csv")))
    assert len(cells) == 9 and all(int(c["replicas_ok"]) == 8 for c in cells)
    fits = json.load(open(tmp_path / "fits.json"))
    assert fits["conductivity_ratio_gamma_nu0.1"]["converged"]
    assert "| paper says |" in (tmp_path / "statements.md").read_text()
