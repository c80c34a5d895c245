"""What one A* search returns."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SearchResult:
    """The optimal leader-configuration sequence and how it was found.

    configurations_xy_m: (K + 1, 3, 2) leader positions at every search step, start first,
    target last (m, x east, y north). step_times_s: (K + 1,) t_k = k * dt_s.
    cost: total edge cost; cost_distance: its travel-distance part (zeta_s times metres);
    cost_presence: its human-presence part (zeta_h times the model's presence measure).
    expansions: nodes expanded (a partially expanded node counts once per expansion);
    successors_generated: successors generated and decided (in bounds, closed, pruned by the
    f-bound, or validated); successors_validated: those that went through the full validity
    checks (lambda_1 at the end and along the segment, swept-hull clearance);
    planning_time_s: wall time of the search (excluding one-off compilation).
    search_memory_bytes: the estimated storage of the node table and open list at the end
    (astar.search_memory_bytes, the figure planner.max_memory_mb bounds).
    mode: "exact" (A*: the cost is optimal) or "anytime" (planner.anytime: a valid plan and a
    proven lower bound of the optimal cost); lower_bound: that bound (exact: the cost itself);
    first_plan_s: the wall time until the first valid plan was known (exact: planning_time_s).
    """

    cost_model: str
    configurations_xy_m: FloatArray
    step_times_s: FloatArray
    cost: float
    cost_distance: float
    cost_presence: float
    expansions: int
    successors_validated: int
    planning_time_s: float
    heuristic_start: float
    successors_generated: int = 0
    search_memory_bytes: int = 0
    mode: str = "exact"
    lower_bound: float | None = None
    first_plan_s: float | None = None

    @property
    def n_steps(self) -> int:
        return int(self.configurations_xy_m.shape[0] - 1)

    @property
    def proven_lower_bound(self) -> float:
        """A lower bound of the optimal cost: the cost itself when it is proven optimal."""
        return self.cost if self.lower_bound is None else min(self.lower_bound, self.cost)

    @property
    def suboptimality_bound(self) -> float:
        """cost / proven lower bound (1: optimal): the plan costs at most this times the best."""
        lower = self.proven_lower_bound
        return 1.0 if lower >= self.cost else (self.cost / lower if lower > 0.0 else math.inf)

    @property
    def optimal(self) -> bool:
        return self.suboptimality_bound == 1.0
