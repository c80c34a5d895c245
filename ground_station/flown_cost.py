"""The cost of the trajectory that is flown, by the planner's own cost model (paper notes 7).

The planner costs each grid step of dt_s seconds as the leaders would fly it alone (a
minimum-jerk step from rest to rest). The vehicles fly the merged trajectory
(`trajectory.LeaderTrajectory`): a merged segment of k steps is one quintic over k * dt_s, so
between its ends the formation is not where the search put it at the same time. This module
re-costs what is flown, on the search's step times t_j = t_0 + j * dt_s:
    distance = zeta_s * sum over leaders of the path length (m): straight segments, exact;
    exposure = zeta_h * integral over the flight of sum over every UAV of Pr(r_i(t), t) dt,
               composite Gauss-Legendre, `SUBSTEPS` parts of 3 nodes per step (the planner
               uses 1 part, on its own per-step timing);
    paper    = zeta_h * sum_j sum_l |Pr(P_l(t_j+1), t_j+1) - Pr(P_l(t_j), t_j)|, P_l the flown
               leader position at the step times.
Presence is dimensionless (paper Section IV); exposure carries seconds (Pr x s).

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ground_station.deformation import desired_states
from ground_station.presence import presence_many
from ground_station.scenario import Scenario
from ground_station.trajectory import LeaderTrajectory

FloatArray = npt.NDArray[np.float64]

SUBSTEPS = 16
"""Gauss-Legendre parts per search step of the flown exposure integral (3 nodes each)."""

_GL_S = np.array([0.5 - math.sqrt(0.15), 0.5, 0.5 + math.sqrt(0.15)])
_GL_W = np.array([5.0, 8.0, 5.0]) / 18.0


@dataclass(frozen=True)
class FlownCost:
    """Cost of a flown trajectory: total = distance + presence (the planner's units)."""

    distance: float
    presence: float

    @property
    def total(self) -> float:
        return self.distance + self.presence


def step_times_s(scenario: Scenario, trajectory: LeaderTrajectory) -> FloatArray:
    """The search's step times t_0 + j * dt_s over the trajectory's duration (s)."""
    n = max(0, round(trajectory.duration_s / scenario.dt_s))
    return np.asarray(trajectory.times_s[0] + scenario.dt_s * np.arange(n + 1), np.float64)


def flown_cost(scenario: Scenario, trajectory: LeaderTrajectory, alphas: FloatArray) -> FlownCost:
    """The cost (module docstring) of flying `trajectory`; alphas (N, 3), leaders first."""
    wp = trajectory.waypoints_xy_m
    distance = scenario.zeta_s * float(np.linalg.norm(np.diff(wp, axis=0), axis=-1).sum())
    bumps = scenario.presence.packed()
    ts = step_times_s(scenario, trajectory)
    if scenario.zeta_h == 0.0 or bumps.shape[0] == 0 or ts.shape[0] < 2:
        return FlownCost(distance=distance, presence=0.0)
    if scenario.cost_model == "paper":
        pos, _, _ = trajectory.sample(ts)  # (J + 1, 3, 2)
        pr = np.stack([_presence(bumps, pos[j], float(t)) for j, t in enumerate(ts)])
        return FlownCost(distance, scenario.zeta_h * float(np.abs(np.diff(pr, axis=0)).sum()))
    dt = scenario.dt_s / SUBSTEPS
    starts = ts[0] + dt * np.arange((ts.shape[0] - 1) * SUBSTEPS)
    nodes = (starts[:, None] + dt * _GL_S[None, :]).ravel()
    weights = np.tile(dt * _GL_W, starts.shape[0])
    pos, vel, acc = trajectory.sample(nodes)
    uav, _, _ = desired_states(np.asarray(alphas, np.float64), pos, vel, acc)  # (n, N, 2)
    under = np.array([_presence(bumps, uav[q], float(t)).sum() for q, t in enumerate(nodes)])
    return FlownCost(distance, scenario.zeta_h * float(weights @ under))


def _presence(bumps: FloatArray, points_xy_m: FloatArray, t_s: float) -> FloatArray:
    p = np.ascontiguousarray(points_xy_m, dtype=np.float64)
    return np.asarray(presence_many(bumps, p[:, 0].copy(), p[:, 1].copy(), t_s), np.float64)
