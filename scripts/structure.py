#!/usr/bin/env python
"""Structure of the dense cells with freud: g(r), psi6, and g(1+) against the virial
(the study is :mod:`jaxdem.structure`; its docstring has the method and the check).

    python scripts/structure.py            # nu = 0.68, 0.70, 0.72; ~70 s on 2 cores
    python scripts/structure.py --quick    # nu = 0.68 only, ~10 s

Writes ``structure.csv``, ``structure.md`` and ``structure.png`` to ``--out``.
"""

import sys

from jaxdem.structure import main

if __name__ == "__main__":
    sys.exit(main())
