"""A* over leading-triangle configurations (paper Section V; paper notes 3, 4, 7, 8, 9).

`plan_deformation(scenario)` returns a `SearchResult`: the optimal sequence of leader
configurations on the grid (one per search step of dt_s), its cost and the search statistics.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from ground_station.planner.result import SearchResult

__all__ = ["SearchResult"]
