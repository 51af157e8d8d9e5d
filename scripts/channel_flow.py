#!/usr/bin/env python
"""Channels between walls: the wall pressure at rest against Henderson's equation of
state, plane Couette flow (profiles, slip, bulk viscosity against Enskog) and a bed
under gravity against the hydrostatic prediction (the study is
:mod:`jaxdem.channel_flow`).

    python scripts/channel_flow.py            # ~2 minutes on 2 cores
    python scripts/channel_flow.py --quick    # ~20 s

Writes channel_flow.{csv,md,png}, channel_flow_couette.{csv,md}, channel_flow_bed.{csv,md},
channel_flow_profiles.{csv,md} and channel_flow_thermal.{csv,md} to ``--out``.
"""

import sys

from jaxdem.channel_flow import main

if __name__ == "__main__":
    sys.exit(main())
