"""Progress of a run's long work (planning, the first compile of the kernels, waiting for the
vehicle processes): an INFO message on a terminal, DEBUG otherwise.

A user at a terminal sees what the run is waiting for (the first plan on a machine compiles
the planner's kernels for 20-40 s; a cold vehicle process compiles its own); a script or a
test reading stderr keeps the one-line contract of bad input (`sim.errors`) and sees these
only with `-v`. The planner's own progress line follows the same rule
(`ground_station.planner.astar`: on a terminal only).
"""

from __future__ import annotations

import logging
import sys


def progress(logger: logging.Logger, message: str, *args: object) -> None:
    """Log `message % args` at INFO if stderr is a terminal, else at DEBUG."""
    logger.log(logging.INFO if sys.stderr.isatty() else logging.DEBUG, message, *args)
