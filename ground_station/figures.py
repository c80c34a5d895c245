"""The paper's figures of one plan (matplotlib, Agg backend; every PNG written atomically).

fig2_paths.png       leaders' paths over the presence field, no-fly zones, start/target formations
fig3_eigenvalues.png lambda_1, lambda_2 of U_CD versus time with the lambda_min line (Figs 3, 6)
fig5_xy.png          X and Y of the leaders (and of a walking person) versus time (Fig 5)
fig7_snapshots.png   3 x 3 formation snapshots at evenly spaced times (Fig 7)

Frame: x east, y north (m); time in s.
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Polygon as PolygonPatch
from shapely.geometry import Polygon as ShapelyPolygon

from ground_station.deformation import (
    deformation_eigenvalues,
    jacobian_and_displacement,
    safety_bounds,
)
from ground_station.plan_io import plan_alphas, write_bytes_atomic
from ground_station.scenario import Scenario
from ground_station.trajectory import LeaderTrajectory, uav_desired_states

FloatArray = npt.NDArray[np.float64]

LEADER_COLOURS = ("tab:blue", "tab:orange", "tab:green")
DENSE_SAMPLES = 2000
HEAT_RESOLUTION = 200
PRESENCE_CMAP = "Greys"


def _save(fig: Figure, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return write_bytes_atomic(path, buf.getvalue())


def _presence_grid(scenario: Scenario, t_s: float) -> FloatArray:
    b = scenario.bounds
    xs = np.linspace(b.x_min_m, b.x_max_m, HEAT_RESOLUTION)
    ys = np.linspace(b.y_min_m, b.y_max_m, HEAT_RESOLUTION)
    gx, gy = np.meshgrid(xs, ys)
    return scenario.presence.evaluate(gx, gy, t_s)


def _heat(ax: Axes, scenario: Scenario, t_s: float) -> Any:
    b = scenario.bounds
    return ax.imshow(
        _presence_grid(scenario, t_s),
        origin="lower",
        extent=(b.x_min_m, b.x_max_m, b.y_min_m, b.y_max_m),
        cmap=PRESENCE_CMAP,
        vmin=0.0,
        vmax=1.0,
        alpha=0.6,
        interpolation="bilinear",
    )


def _zones(ax: Axes, scenario: Scenario) -> None:
    margin = scenario.epsilon_m + scenario.delta_m
    for k, zone in enumerate(scenario.zones):
        ax.add_patch(
            PolygonPatch(
                zone,
                closed=True,
                facecolor="red",
                edgecolor="darkred",
                alpha=0.55,
                label="no-fly zone" if k == 0 else None,
            )
        )
        inflated = ShapelyPolygon(zone).buffer(margin, join_style="round")
        xy = np.asarray(inflated.exterior.coords)
        ax.plot(
            xy[:, 0],
            xy[:, 1],
            "--",
            color="red",
            lw=1.0,
            label=f"zone + (epsilon + delta) = {margin:g} m" if k == 0 else None,
        )


def _formation(
    ax: Axes, everyone_xy_m: FloatArray, *, colour: str, label: str | None, numbers: bool
) -> None:
    tri = everyone_xy_m[:3]
    closed = np.vstack([tri, tri[:1]])
    ax.plot(closed[:, 0], closed[:, 1], "-", color=colour, lw=1.2, label=label)
    ax.plot(everyone_xy_m[:, 0], everyone_xy_m[:, 1], "o", color=colour, ms=3.5)
    if numbers:
        for i, (x, y) in enumerate(tri):
            ax.annotate(
                str(i + 1),
                (x, y),
                textcoords="offset points",
                xytext=(4, 4),
                fontsize=8,
                fontweight="bold",
                color=colour,
            )


def _frame(ax: Axes, scenario: Scenario) -> None:
    b = scenario.bounds
    ax.set_xlim(b.x_min_m, b.x_max_m)
    ax.set_ylim(b.y_min_m, b.y_max_m)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")


def _moving_bumps(scenario: Scenario) -> list[Any]:
    return [b for b in scenario.presence.bumps if b.moving]


def _dense_times(trajectory: LeaderTrajectory) -> FloatArray:
    return np.linspace(trajectory.times_s[0], trajectory.times_s[-1], DENSE_SAMPLES)


def fig_paths(scenario: Scenario, trajectory: LeaderTrajectory, path: Path) -> Path:
    """Fig 2: leaders' paths over the presence field at t = 0, zones, start/target formations."""
    fig, ax = plt.subplots(figsize=(8, 6.5))
    image = _heat(ax, scenario, float(trajectory.times_s[0]))
    fig.colorbar(image, ax=ax, label="Pr(Human)", shrink=0.8)
    _zones(ax, scenario)
    ts = _dense_times(trajectory)
    pos, _, _ = trajectory.sample(ts)
    for i in range(3):
        ax.plot(pos[:, i, 0], pos[:, i, 1], "-", color=LEADER_COLOURS[i], lw=1.6,
                label=f"leader {i + 1}")  # fmt: skip
        wp = trajectory.waypoints_xy_m[:, i]
        ax.plot(wp[:, 0], wp[:, 1], ".", color=LEADER_COLOURS[i], ms=4)
    for bump in _moving_bumps(scenario):
        track = np.array([bump.centre_at(float(t)) for t in ts])
        ax.plot(track[:, 0], track[:, 1], ":", color="purple", lw=2.0, label="walker track")
        ax.plot(*track[0], "o", color="purple", ms=5)
    alphas = plan_alphas(scenario)
    start, _, _ = uav_desired_states(trajectory, alphas, trajectory.times_s[:1])
    end, _, _ = uav_desired_states(trajectory, alphas, trajectory.times_s[-1:])
    _formation(ax, start[0], colour="black", label="initial formation", numbers=True)
    _formation(ax, end[0], colour="magenta", label="target formation", numbers=True)
    _frame(ax, scenario)
    ax.set_title(f"{scenario.name}: leaders' paths ({scenario.cost_model} cost)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=4, fontsize=7)
    return _save(fig, path)


def fig_eigenvalues(
    scenario: Scenario, trajectory: LeaderTrajectory, lambda_min: float, path: Path
) -> Path:
    """Figs 3/6: eigenvalues lambda_1 <= lambda_2 of U_CD versus time, with lambda_min."""
    ts = _dense_times(trajectory)
    pos, _, _ = trajectory.sample(ts)
    q, _ = jacobian_and_displacement(pos, scenario.leaders_initial)
    lam1, lam2 = deformation_eigenvalues(q)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(ts, lam1, color="tab:blue", label="lambda_1")
    ax.plot(ts, lam2, color="tab:orange", label="lambda_2")
    ax.axhline(lambda_min, color="red", ls="--", label=f"lambda_min = {lambda_min:.3f}")
    for t in trajectory.times_s:
        ax.axvline(float(t), color="0.85", lw=0.5, zorder=0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("eigenvalues of U_CD")
    ax.set_xlim(float(ts[0]), float(ts[-1]))
    ax.set_title(f"{scenario.name}: deformation eigenvalues (min lambda_1 = {lam1.min():.3f})")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def fig_xy(scenario: Scenario, trajectory: LeaderTrajectory, path: Path) -> Path:
    """Fig 5: X (top) and Y (bottom) of the leaders and of every walking person versus time."""
    ts = _dense_times(trajectory)
    pos, _, _ = trajectory.sample(ts)
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    walkers = _moving_bumps(scenario)
    for c, (ax, name) in enumerate(zip(axes, ("X east (m)", "Y north (m)"), strict=True)):
        for i in range(3):
            ax.plot(ts, pos[:, i, c], color=LEADER_COLOURS[i], label=f"leader {i + 1}")
        for k, bump in enumerate(walkers):
            track = np.array([bump.centre_at(float(t)) for t in ts])
            ax.plot(ts, track[:, c], ":", color="purple", lw=2.0,
                    label="walking person" if k == 0 else None)  # fmt: skip
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[1].set_xlabel("t (s)")
    axes[0].set_title(f"{scenario.name}: leaders' positions versus time")
    return _save(fig, path)


def fig_snapshots(scenario: Scenario, trajectory: LeaderTrajectory, path: Path) -> Path:
    """Fig 7: formation at 9 evenly spaced times over the presence field of that time."""
    times = np.linspace(trajectory.times_s[0], trajectory.times_s[-1], 9)
    alphas = plan_alphas(scenario)
    everyone, _, _ = uav_desired_states(trajectory, alphas, times)
    fig, axes = plt.subplots(3, 3, figsize=(12, 10))
    for ax, t, uavs in zip(axes.ravel(), times, everyone, strict=True):
        _heat(ax, scenario, float(t))
        _zones(ax, scenario)
        _formation(ax, uavs, colour="tab:blue", label=None, numbers=True)
        for bump in _moving_bumps(scenario):
            ax.plot(*bump.centre_at(float(t)), "o", color="purple", ms=6)
        _frame(ax, scenario)
        ax.set_title(f"t = {t:.1f} s", fontsize=9)
        ax.tick_params(labelsize=7)
        ax.xaxis.label.set_size(8)
        ax.yaxis.label.set_size(8)
    fig.suptitle(f"{scenario.name}: formation snapshots")
    fig.tight_layout()
    return _save(fig, path)


def write_figures(
    scenario: Scenario,
    trajectory: LeaderTrajectory,
    plan_doc: Mapping[str, Any],
    out_dir: str | Path,
) -> list[Path]:
    """Write the four figures into out_dir; returns their paths (fig2, fig3, fig5, fig7)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    safety = plan_doc.get("safety", {}) if isinstance(plan_doc, Mapping) else {}
    lam_min = safety.get("lambda_min") if isinstance(safety, Mapping) else None
    if not isinstance(lam_min, int | float):
        lam_min = safety_bounds(
            scenario.leaders_initial,
            scenario.followers_initial,
            scenario.epsilon_m,
            scenario.delta_m,
        ).lambda_min
    return [
        fig_paths(scenario, trajectory, out / "fig2_paths.png"),
        fig_eigenvalues(scenario, trajectory, float(lam_min), out / "fig3_eigenvalues.png"),
        fig_xy(scenario, trajectory, out / "fig5_xy.png"),
        fig_snapshots(scenario, trajectory, out / "fig7_snapshots.png"),
    ]
