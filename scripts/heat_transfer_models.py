#!/usr/bin/env python
"""Heat transfer beyond Hunt's assumptions (the study is :mod:`jaxdem.heat_models`; so far
the speed-dependent heat-transfer coefficient).

    python scripts/heat_transfer_models.py            # ~1 min on 2 cores
    python scripts/heat_transfer_models.py --quick    # seconds

Writes heat_transfer_models.{csv,md,png} to ``--out``.
"""

import sys

from jaxdem.heat_models import main

if __name__ == "__main__":
    sys.exit(main())
