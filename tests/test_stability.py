"""Quick stability cases of jaxdem.stability (dense, dilute, stiff thermal, geometry, float32).

Each case runs the engine on a stiff or extreme configuration and checks status
codes, energy and momentum conservation, the smallest separation, NaN counts and
the case's physics (see the module docstring).  The full set (dense N = 256,
nu = 0.001 with N = 4096, 1e7 collisions in one replica) is script-only:
``python scripts/stability.py``.  Cases already covered by tests/test_engine.py
(collinear three-disk collision, disks at rest, disk on the boundary, N = 2
against the oracle) are referenced there, not repeated.
"""

import pytest

from jaxdem import stability

QUICK = [c for c in stability.cases() if c.quick]

# Known limits that a quick case exercises would be listed here with a strict
# xfail (case name -> reason).  The former one, float32 at nu = 0.001 (flights of
# 277 d overlapping by 0.5 d through the r^2 eps32 cancellation of the
# discriminant), passes since the discriminant is computed as |v|^2 - (r x v)^2.
KNOWN_FAILURES: dict = {}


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
