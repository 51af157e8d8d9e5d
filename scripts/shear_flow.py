#!/usr/bin/env python
"""Simple shear (Lees-Edwards): the steady state of inelastic disks against the
elastic-transport closure, and the NEMD viscosity of elastic disks against the
equilibrium Einstein-Helfand value (the study is :mod:`jaxdem.shear_flow`).

    python scripts/shear_flow.py            # ~20 minutes on 2 cores
    python scripts/shear_flow.py --quick    # ~20 s

Writes shear_flow.{csv,md,png} and shear_flow_nemd.csv to ``--out``.
"""

import sys

from jaxdem.shear_flow import main

if __name__ == "__main__":
    sys.exit(main())
