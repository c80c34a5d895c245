"""`python -m ground_station ...`: see ground_station.cli."""

import sys

from ground_station.cli import main

sys.exit(main())
