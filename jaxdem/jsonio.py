"""Strict JSON output shared by the CLI commands: NaN/inf become null, NumPy scalars
and arrays become Python numbers and lists."""

from __future__ import annotations

import json
import math

import numpy as np

__all__ = ["strict", "dumps"]


def _default(value):
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value)}")


def strict(obj):
    """``obj`` with NumPy types converted and non-finite floats replaced by None."""
    obj = json.loads(json.dumps(obj, default=_default))

    def clean(o):
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, list):
            return [clean(v) for v in o]
        if isinstance(o, float) and not math.isfinite(o):
            return None
        return o

    return clean(obj)


def dumps(obj) -> str:
    return json.dumps(strict(obj), indent=2)
