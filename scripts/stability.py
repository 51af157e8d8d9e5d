#!/usr/bin/env python
"""Numerical stability of jaxdem on stiff and extreme cases (the suite is
:mod:`jaxdem.stability`; its docstring lists the groups and checks).

    python scripts/stability.py --quick     # ~1 min on 2 cores
    python scripts/stability.py             # full mode, ~2-3 min

Writes ``stability.csv`` and ``stability.md`` to ``--out`` (default results/).
"""

import sys

from jaxdem.stability import main

if __name__ == "__main__":
    sys.exit(main())
