#!/usr/bin/env python
"""A vibrated bed: inelastic disks on a floor y = A (1 + sin 2 pi F t) under gravity; the
granular temperature and the centre of mass's height against the floor's peak speed
V = 2 pi F A (their power laws V^alpha), the steady state's momentum balance, and the
profiles (the study is :mod:`jaxdem.vibrated_bed`).

    python scripts/vibrated_bed.py            # ~12 minutes on 2 cores
    python scripts/vibrated_bed.py --quick    # ~40 s

Writes vibrated_bed.{csv,md,png}, vibrated_bed_profiles.{csv,md} and vibrated_bed_rise.csv to
``--out``.  ``--quick`` equilibrates too briefly for a steady bed: its momentum-balance
column is a smoke check, not the measurement (the full run is within ~2 sem).
"""

import sys

from jaxdem.vibrated_bed import main

if __name__ == "__main__":
    sys.exit(main())
