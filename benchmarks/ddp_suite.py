"""The DDP convergence suite from a source checkout: ``python benchmarks/ddp_suite.py ...`` is
``orbit-raising ddp-suite ...`` (the suite itself is :mod:`training.ddp_suite`)."""

import sys

from training.ddp_suite import main

if __name__ == "__main__":
    sys.exit(main())
