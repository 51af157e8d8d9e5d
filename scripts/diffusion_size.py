#!/usr/bin/env python
"""Self-diffusion of elastic disks at nu = 0.3 against N (64 ... 4096; cells from 1024): the 2D
long-time tail's ln N growth against its mode-coupling slope (the study is
:mod:`jaxdem.finite_size`).

    python scripts/diffusion_size.py            # ~35 min on 2 cores (N = 2048: 9 min, 4096: 20 min)
    python scripts/diffusion_size.py --quick    # ~20 s

Writes diffusion_size.{csv,md,png} to ``--out``.
"""

import sys

from jaxdem.finite_size import main

if __name__ == "__main__":
    sys.exit(main())
