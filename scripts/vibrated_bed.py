#!/usr/bin/env python
"""A vibrated bed: inelastic disks on a floor y = A (1 + sin 2 pi F t) under gravity; the
granular temperature and the centre of mass's height against the floor's peak speed
V = 2 pi F A (their power laws V^alpha), the steady state's momentum balance, and the
profiles (the study is :mod:`jaxdem.vibrated_bed`).

    python scripts/vibrated_bed.py            # ~15 minutes on 2 cores
    python scripts/vibrated_bed.py --quick    # ~40 s

Writes vibrated_bed.{csv,md,png} and vibrated_bed_profiles.csv to ``--out``.
"""

import sys

from jaxdem.vibrated_bed import main

if __name__ == "__main__":
    sys.exit(main())
