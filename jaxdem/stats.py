"""Ensemble statistics: means with standard errors over healthy replicas.

Contract: plain NumPy on the host, float64.  A quantity is reported as
``{"mean", "sem", "n"}``: the mean over the replicas whose status is OK and
whose value is finite, and the standard error of that mean (sample standard
deviation with ddof = 1 over sqrt(n)).  With a single replica the standard
error comes from batch means over the chunks of the run (blocking), when at
least four blocks exist; otherwise it is ``nan`` (JSON ``null``), never 0.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["mean_sem", "block_sem", "in_sem", "against_theory"]


def block_sem(series, n_blocks: int = 8) -> float:
    """Standard error of the mean of a time series by batch means (``n_blocks`` blocks)."""
    series = np.asarray(series, dtype=np.float64)
    series = series[np.isfinite(series)]
    n_blocks = min(n_blocks, series.size)
    if n_blocks < 4:
        return math.nan
    usable = series[: series.size - series.size % n_blocks]
    blocks = usable.reshape(n_blocks, -1).mean(axis=1)
    return float(blocks.std(ddof=1) / math.sqrt(n_blocks))


def mean_sem(values, healthy=None, series=None) -> dict:
    """Mean and standard error of per-replica ``values`` over ``healthy`` replicas.

    ``series`` (shape (chunks, replicas)) supplies per-chunk values for the
    blocking estimate used when only one replica is healthy.
    """
    values = np.asarray(values, dtype=np.float64)
    mask = np.isfinite(values)
    if healthy is not None:
        mask &= np.asarray(healthy, dtype=bool)
    kept = values[mask]
    n = int(kept.size)
    if n == 0:
        return {"mean": math.nan, "sem": math.nan, "n": 0}
    mean = float(kept.mean())
    if n >= 2:
        sem = float(kept.std(ddof=1) / math.sqrt(n))
    elif series is not None:
        sem = block_sem(np.asarray(series)[:, mask][:, 0])
    else:
        sem = math.nan
    return {"mean": mean, "sem": sem, "n": n}


def in_sem(row: dict, key: str, theory: str = "theory") -> float:
    """(row[key] - row[key + "_" + theory]) / row[key + "_sem"]: a study row's
    deviation from its theory in standard errors."""
    return (row[key] - row[f"{key}_{theory}"]) / row[f"{key}_sem"]


def against_theory(row: dict, key: str, digits: int = 4, theory: str = "theory") -> str:
    """Three Markdown cells of a study row: "value ± sem | theory | deviation/sem"."""
    return (f"{row[key]:.{digits}f} ± {row[f'{key}_sem']:.{digits}f} | "
            f"{row[f'{key}_{theory}']:.{digits}f} | {in_sem(row, key, theory):+.1f}")
