"""`python -m sim ...`: see sim.cli (also installed as the `cdf-sim` command)."""

import sys

from sim.cli import build_parser, main

__all__ = ["build_parser", "main"]  # tests and scripts import them from here too

if __name__ == "__main__":
    sys.exit(main())
