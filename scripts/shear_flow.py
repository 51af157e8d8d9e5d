#!/usr/bin/env python
"""Simple shear (Lees-Edwards): the steady state of inelastic disks against the
elastic-transport closure, and the NEMD viscosity of elastic disks against the
equilibrium Einstein-Helfand value (the study is :mod:`jaxdem.shear_flow`).

    python scripts/shear_flow.py                  # ~20 minutes on 2 cores
    python scripts/shear_flow.py --quick          # ~20 s
    python scripts/shear_flow.py --only tensors   # the D and k tensors alone (~1 min)

Writes shear_flow.{csv,md,png}, shear_flow_nemd.{csv,md}, shear_flow_fit_temperature.csv,
shear_flow_tensors.{csv,md,png} and shear_flow_fit_d_{xx,yy,xy}.csv to ``--out``
(``--only steady`` or ``--only tensors``: that part's files alone).  The fit CSVs are
what ``jaxdem fit`` reads for the correction-factor models (``shear_temperature``,
``shear_temperature_gaussian``, ``sheared_diffusion_*``).
"""

import sys

from jaxdem.shear_flow import main

if __name__ == "__main__":
    sys.exit(main())
