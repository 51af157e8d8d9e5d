#!/usr/bin/env python
"""Heat transfer beyond Hunt's assumptions (the study is :mod:`jaxdem.heat_models`): a
speed-dependent heat-transfer coefficient, contact conduction, dissipation heating,
finite Biot numbers and thermal walls.

    python scripts/heat_transfer_models.py            # a few minutes on 2 cores
    python scripts/heat_transfer_models.py --quick    # seconds

Writes heat_transfer_models.{csv,md,png}, contact_conduction.{csv,md},
dissipation_heating.{csv,md}, finite_biot.{csv,md} and thermal_walls.{csv,md} to
``--out``.
"""

import sys

from jaxdem.heat_models import main

if __name__ == "__main__":
    sys.exit(main())
