#!/usr/bin/env python
"""The homogeneous cooling state of inelastic disks (the study is :mod:`jaxdem.cooling`;
its docstring has every formula and where it comes from).

    python scripts/homogeneous_cooling.py            # ~6 min on 2 cores
    python scripts/homogeneous_cooling.py --quick    # ~15 s (also a test)

Writes homogeneous_cooling.{csv,md,png}, rough_cooling.{csv,md,png} and (the full run's
large boxes only) clustering.png to ``--out``.
"""

import sys

from jaxdem.cooling import main

if __name__ == "__main__":
    sys.exit(main())
