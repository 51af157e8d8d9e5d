#!/usr/bin/env python
"""Simple shear (Lees-Edwards): the steady state of inelastic disks against the
elastic-transport closure, and the NEMD viscosity of elastic disks against the
equilibrium Einstein-Helfand value (the study is :mod:`jaxdem.shear_flow`).

    python scripts/shear_flow.py                  # every part: ~1.5 h on 2 cores (steady
                                                  # ~30 min, tensors ~1 min, sizes ~54 min)
    python scripts/shear_flow.py --quick          # ~20 s
    python scripts/shear_flow.py --only tensors   # the D and k tensors alone (~1 min)

Writes shear_flow.{csv,md,png}, shear_flow_nemd.{csv,md}, shear_flow_fit_temperature.csv,
shear_flow_tensors.{csv,md,png}, shear_flow_fit_d_{xx,yy,xy}.csv, shear_flow_sizes.{csv,md}
and shear_clustering.png (the sizes part) to ``--out``
(``--only steady`` or ``--only tensors``: that part's files alone).  The fit CSVs are
what ``jaxdem fit`` reads for the correction-factor models (``shear_temperature``,
``shear_temperature_gaussian``, ``sheared_diffusion_*``).
"""

import sys

from jaxdem.shear_flow import main

if __name__ == "__main__":
    sys.exit(main())
