"""Every observer measures the same with cells as with all pairs (same collisions,
so the same numbers to round-off): one short ensemble run per family of observers,
every number of the summary compared."""

import jaxdem as jd
import pytest

#: Round-off diagnostics (momentum ~ 1e-16, energy drift, the closest approach), whose
#: relative difference is noise, and timings.
_SKIP = ("momentum", "energy_drift", "min_separation", "seconds", "per_second", "provenance",
         "compile", "cell_capacity", "neighbours")


def _numbers(tree, prefix=""):
    out = {}
    if isinstance(tree, dict):
        for key, value in tree.items():
            out.update(_numbers(value, f"{prefix}/{key}"))
    elif isinstance(tree, (list, tuple)):
        for i, value in enumerate(tree):
            out.update(_numbers(value, f"{prefix}[{i}]"))
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool):
        out[prefix] = float(tree)
    return out


@pytest.mark.parametrize("kw", [
    dict(bifo=(0.1, 1.0), slices=2, speed_bins=8, stress=True),
    dict(diffusion=True, transport=True, profiles=4, diffusion_lags=21),
    dict(restitution=0.9, cooling=True),
    dict(walls="moving:2", restitution=0.9, profiles=4, bifo=(1.0,), wall_temperatures=(0.0, 1.0)),
    dict(shear_rate=0.6, restitution=0.85, diffusion=True, diffusion_lags=21, bifo=(1.0,))],
    ids=["thermal-slices-speeds-stress", "diffusion-transport-profiles", "cooling",
         "couette-thermal-walls", "sheared-diffusion-thermal"])
def test_observers_agree_between_cells_and_all_pairs(kw):
    run = dict(replicas=2, collisions_per_particle=4, equilibrate=1, seed=2, progress=False)
    a = _numbers(jd.simulate(jd.Scene(300, 0.4, neighbours="all-pairs", **kw), **run).summary())
    c = _numbers(jd.simulate(jd.Scene(300, 0.4, neighbours="cells", **kw), **run).summary())
    keys = [k for k in a if not any(s in k for s in _SKIP)]
    assert len(keys) > 20 and set(keys) <= set(c)
    for key in keys:
        # The two runs take the same collisions, but chaos grows their round-off:
        # thermal scenes melt over 10 collisions per disk first, after which the
        # states differ by ~1e-8.  An observer that miscounted an escape event
        # would be off by the escapes' share of events (~30 %), far outside.
        rel = 1e-2 if "sem" in key else 1e-4
        assert c[key] == pytest.approx(a[key], rel=rel, abs=1e-5), key
