"""Errors of the simulator: one root, `SimError`, for every error class defined in `sim`.

Two kinds of `SimError` reach the command line (`sim.cli`):

- bad input (the default): a command line, file or value that cannot be run as given. The
  message is one line naming the field (option) and the value; `python -m sim` prints
  `error: <message>` on stderr, no traceback, and exits with status 2. `SimInputError` is
  the plain one; every module's own error class (`RecordError`, `ReplayError`,
  `BusArgumentError`, ...) derives from `SimError` too. The ones that were `ValueError`s
  stay `ValueError`s as well, so that older callers catching ValueError still do.
- `SimRunError`: a run that could not go on (a child process died before it was ready, the
  recorder process failed): one line too, exit status 1, as a run that failed.

Anything else that escapes a command is an internal error (a bug): its traceback is printed
and the exit status is 1. `exit_status` is the status `python -m sim` exits with.

This module imports nothing: every other module of `sim` may import it.
"""

from __future__ import annotations


class SimError(Exception):
    """Root of every error raised by the `sim` package (bad input unless a SimRunError)."""

    exit_status: int = 2


class SimInputError(SimError, ValueError):
    """A value that cannot be run as given; the message names the field and the value."""


class SimRunError(SimError):
    """A run that could not go on (not bad input): one line, exit status 1."""

    exit_status = 1
