#!/usr/bin/env python
"""Binary hard-disk mixtures against the Jenkins-Mancini contact values (the study is
:mod:`jaxdem.mixtures`; its docstring has the formulas).

    python scripts/mixtures.py            # ~25 s on 2 cores
    python scripts/mixtures.py --quick    # seconds (also a test)

Writes mixtures.{csv,md,png} to ``--out``.
"""

import sys

from jaxdem.mixtures import main

if __name__ == "__main__":
    sys.exit(main())
