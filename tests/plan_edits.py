"""Edits of a planned plan.json that must be refused before flight (issue 10, point 4).

The four ways the issue found to make a plan unsafe, applied to case 1's planned plan.json
(`python -m ground_station plan sim/scenarios/case1.toml`): a waypoint moved into a no-fly
zone, collinear leaders, one follower's alpha changed with the row sum kept, and a segment
made too fast. `EDITS[name] = (edit, check, where)`: the edit (in place, on the JSON document)
and what the refusal must name: the first failing check of `ground_station.plan_verify` and
where it fails.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

Doc = dict[str, Any]

# Waypoint 24 (t = 116 s) has leader 1 at (25, 8) m, 1 m north of the building x 24..30 m,
# y 0..7 m; its neighbours are 4 s before and 24 s after.


def waypoint_into_zone(doc: Doc) -> None:
    """Translate waypoint 24 by 2 m south: leader 1 at (25, 6) m, 1 m inside the building.

    A translation keeps Q_CD, so Theorem 1 and the triangles are untouched, and the segments
    stay slow (2.2 m in 4 s): only the no-fly-zone check can refuse it.
    """
    for p in doc["leader_waypoints"][24]["leaders_xy_m"]:
        p[1] -= 2.0


def collinear_leaders(doc: Doc) -> None:
    """Put leader 3 of waypoint 24 on the midpoint of leaders 1 and 2 (a degenerate triangle)."""
    tri = doc["leader_waypoints"][24]["leaders_xy_m"]
    tri[2] = [0.5 * (tri[0][0] + tri[1][0]), 0.5 * (tri[0][1] + tri[1][1])]


def changed_alpha(doc: Doc) -> None:
    """Follower UAV 9: alpha_1 += 0.05, alpha_2 -= 0.05 (the row still sums to 1)."""
    row = doc["alphas"][8]
    row[0] += 0.05
    row[1] -= 0.05


def too_fast(doc: Doc) -> None:
    """Segment 24 (6 m, 24 s) squeezed into 2 s: peak 5.625 m/s (limit 5) and 8.7 m/s^2 (3)."""
    doc["leader_waypoints"][25]["t_s"] = doc["leader_waypoints"][24]["t_s"] + 2.0


EDITS: dict[str, tuple[Callable[[Doc], None], str, str]] = {
    # name: (edit, check named first, where)
    "waypoint_in_nfz": (waypoint_into_zone, "nfz", "UAV 1 on segment 23"),
    "collinear_leaders": (collinear_leaders, "triangle", "(waypoint 24)"),
    "changed_alpha": (changed_alpha, "alphas", "UAV 9"),
    "too_fast": (too_fast, "speed", "UAV 1 on segment 24"),
}


def edited(doc: Doc, edit: Callable[[Doc], None]) -> Doc:
    """A deep copy of doc with edit applied."""
    out = copy.deepcopy(doc)
    edit(out)
    return out
