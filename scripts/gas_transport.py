#!/usr/bin/env python
"""Shear viscosity and thermal conductivity of the hard-disk gas at rest (Einstein-Helfand)
against Enskog (the study is :mod:`jaxdem.gas_transport`).

    python scripts/gas_transport.py            # a few minutes on 2 cores
    python scripts/gas_transport.py --quick    # ~10 s

Writes gas_transport.{csv,md,png} to ``--out``.
"""

import sys

from jaxdem.gas_transport import main

if __name__ == "__main__":
    sys.exit(main())
