"""Quick stability cases of scripts/stability.py (dense, dilute, stiff thermal, geometry, float32).

Each case runs the engine on a stiff or extreme configuration and checks status
codes, energy and momentum conservation, the smallest separation, NaN counts and
the case's physics (see the script's docstring).  The full set (dense N = 256,
nu = 0.001 with N = 4096, 1e7 collisions in one replica) is script-only:
``python scripts/stability.py``.  Cases already covered by tests/test_engine.py
(collinear three-disk collision, disks at rest, disk on the boundary, N = 2
against the oracle) are referenced there, not repeated.
"""

import importlib.util
import pathlib
import sys

import pytest

_PATH = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "stability.py"
_spec = importlib.util.spec_from_file_location("jaxdem_stability_script", _PATH)
stability = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = stability  # dataclasses look their module up there
_spec.loader.exec_module(stability)

QUICK = [c for c in stability.cases() if c.quick]

# Known limit, documented (not hidden): float32 resolves the impact parameter of a
# pair predicted from a distance r only to ~2.4 r^2 eps32 (cancellation in
# b^2 - v^2 (|r|^2 - 1), jaxdem/engine.py::pair_prediction), so with flights of
# lambda = 277 d (nu = 0.001) pairs overlap by ~4e-3 d > the 2e-3 tolerance and
# are flagged OVERLAP.  float32 is safe for lambda <~ 60 d (nu >~ 0.005).
KNOWN_FAILURES = {
    "float32-0.001-256": "float32 impact-parameter cancellation at lambda = 277 d (see module comment)",
}


def _param(case):
    marks = ()
    if case.name in KNOWN_FAILURES:
        marks = (pytest.mark.xfail(strict=True, reason=KNOWN_FAILURES[case.name]),)
    return pytest.param(case, id=case.name, marks=marks)


@pytest.mark.parametrize("case", [_param(c) for c in QUICK])
def test_quick_case(case):
    row = case.run()
    assert row["verdict"].startswith("PASS"), f"{row['case']}: {row['notes']} [{row['metrics']}]"
    assert row["nan_count"] == 0


def test_known_failures_are_quick_cases():
    names = {c.name for c in QUICK}
    assert set(KNOWN_FAILURES) <= names
