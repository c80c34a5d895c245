"""The paper's figures of a plan (ground_station.figures)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from ground_station.figures import write_figures
from ground_station.plan_io import build_plan_document
from ground_station.planner.planning import plan_deformation
from ground_station.trajectory import build_leader_trajectory
from tests.scenarios_small import small_scenario, walker_presence

pytestmark = pytest.mark.unit

NAMES = ["fig2_paths.png", "fig3_eigenvalues.png", "fig5_xy.png", "fig7_snapshots.png"]


@pytest.mark.slow
@pytest.mark.parametrize("moving", [False, True])
def test_four_valid_pngs(tmp_path: Path, moving: bool) -> None:
    scenario = small_scenario()
    result = plan_deformation(scenario, progress=False)
    traj = build_leader_trajectory(result, scenario)
    doc = build_plan_document(scenario, result, traj)
    if moving:  # the same flight drawn over a walking person (exercises the walker layers)
        scenario = dataclasses.replace(scenario, presence=walker_presence(traj.duration_s))
    paths = write_figures(scenario, traj, doc, tmp_path)
    assert [p.name for p in paths] == NAMES
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(NAMES)  # no temp files left
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert p.stat().st_size > 20_000
        image = mpimg.imread(p)
        assert image.ndim == 3 and image.shape[0] > 300 and image.shape[1] > 500
        # not blank: many distinct colours
        assert np.unique(image.reshape(-1, image.shape[2])[::7], axis=0).shape[0] > 50
