"""Errors of the ground station: one base class, structured subclasses.

Every error a user can cause carries a one-line message that names the offending field and
value; the command line prints that line and exits with status 2, never a traceback.
"""

from __future__ import annotations

from dataclasses import dataclass


class GroundStationError(Exception):
    """Base class of every error raised by the ground station."""


@dataclass(frozen=True)
class FieldProblem:
    """One bad field of an input file: its dotted path, the value found and what is wrong."""

    field: str
    value: object
    reason: str

    def __str__(self) -> str:
        return f"{self.field}: {self.reason} (got {self.value!r})"


class ScenarioError(GroundStationError):
    """A scenario file that cannot be flown; lists every bad field found."""

    def __init__(self, source: str, problems: list[FieldProblem]) -> None:
        self.source = source
        self.problems = tuple(problems)
        joined = "; ".join(str(p) for p in self.problems)
        super().__init__(f"{source}: {joined}")


class PlanningError(GroundStationError):
    """The planner found no valid deformation; the message says why."""


class NoValidDeformationError(PlanningError):
    """The search ended without reaching the target configuration.

    `reason` is one of: "target_violates_lambda_min", "target_in_no_fly_zone",
    "start_invalid", "infeasible" (proved before the search), "search_exhausted",
    "node_limit", "memory_limit", "time_limit" (the CPU time limit).
    """

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"no valid deformation ({reason}): {detail}")


class PlanFileError(GroundStationError):
    """A plan.json that is missing, unreadable or malformed."""


class PlanVerificationError(PlanFileError):
    """A well-formed plan that must not fly: one of `plan_verify`'s checks failed.

    The message is one line, "<source>: plan refused (<check>): <where and the value>"; the
    fields repeat it for programs: check (the first failing check's name), where (its segment
    and/or UAV), value and bound (in the check's unit), failing (every failing check's name).
    A PlanFileError, so every entry point that loads a plan exits 2 on it.
    """

    def __init__(
        self,
        message: str,
        *,
        check: str,
        where: str,
        value: float,
        bound: float,
        failing: tuple[str, ...],
    ) -> None:
        super().__init__(message)
        self.check = check
        self.where = where
        self.value = value
        self.bound = bound
        self.failing = failing
