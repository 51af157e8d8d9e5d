"""A speed guard that does not time anything: the kernels XLA emits per batched event.

On XLA:CPU every kernel of the event loop's body is a call of its own (~0.5-2 us
each at N = 64, R = 64), and the row pass must stay one vectorized loop: a
second consumer of one of its quotients, or a per-disk value stacked where a
broadcast would do, makes XLA split the work into more loops (measured: the
row split in two is 3.5x slower; stacking the collision's per-disk velocity
changes instead of broadcasting one impulse added five kernels, +2.5 us per
event).  ``jaxdem.bench.event_kernels`` reads the optimized HLO of the
compiled batched chunk; these budgets are the counts of the engine as
committed (jax 0.10.2, XLA:CPU), and a change that raises one fails here.
Lower counts pass: update the budget down when a change removes kernels.
"""

import jax
import pytest

import jaxdem as jd
from jaxdem.bench import event_kernels

#: scene -> (kernels per event, sampled chunk?)
BUDGET = {
    "dynamics, row horizons": (jd.Scene(64, 0.6), 31, False),
    "dynamics, pair horizons": (jd.Scene(64, 0.6, horizons="pair"), 29, False),
    "dynamics, float32": (jd.Scene(64, 0.4, dtype="float32"), 31, False),
    "thermal, 4 channels, 10 slices": (jd.Scene(64, 0.3, bifo=(0.1, 1, 10, 100), slices=10),
                                       42, False),
    "speed bins": (jd.Scene(64, 0.3, speed_bins=12), 37, False),
    "diffusion, sampled": (jd.Scene(64, 0.3, diffusion=True), 31, True),
}

# The programs are compiled as users' are (default_codegen): the emitters decide
# some fusions (the suite's loop emitters hid a (5, N) copy per event in a fused
# gather that the default ones keep, tests/test_cells.py).
pytestmark = [pytest.mark.skipif(jax.default_backend() != "cpu",
                                 reason="the budget is for XLA:CPU's kernels"),
              pytest.mark.default_codegen]


@pytest.mark.parametrize("name", list(BUDGET))
def test_event_kernels_within_budget_and_one_row_loop(name):
    scene, budget, sampled = BUDGET[name]
    found = event_kernels(scene, replicas=64, sampled=sampled)
    assert found["row_fusions"] == 1, f"{name}: the row is split into {found['row_fusions']} loops"
    assert found["kernels"] <= budget, (
        f"{name}: {found['kernels']} kernels per event, budget {budget} ({found['kinds']})")
