"""Onboard logs merged into a replay (`python -m sim replay RUN.mcap --onboard FILE...`).

A vehicle's onboard log (`vehicle-<sysid>.ulg`, a ULog written by `vehicle.onboard_log`)
holds what never crosses the link: the 14-state, the autopilot's desired state, the outer
loop's command and the inner loop's inputs at the 50 Hz control rate, and every autopilot
event. A replay that is given these files reads them with pyulog
(`vehicle.onboard_log.read_onboard_ulog`), adds them to the rerun recording it rebuilds from
the bus record, on the same `sim_time` timeline (both use simulated time since the run's
start), and lays them out in a second blueprint tab, "onboard":

| entity | what (units) |
|---|---|
| `cdf/uav/<sysid>/onboard/<column>` | one scalar series per column of `ONBOARD_VIEWS` |
| `cdf/uav/<sysid>/onboard/events` | the autopilot's events (modes, items, rejections), leveled |

PX4's own tools open the onboard logs directly (PlotJuggler, Flight Review, pyulog); this is
the merge with the bus record for rerun.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sim.errors import SimError

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

    from sim.view.pipeline import ViewPlan

ONBOARD_VIEWS: dict[str, tuple[str, ...]] = {
    "attitude and outer-loop command (rad)": (
        "roll_rad",
        "pitch_rad",
        "cmd_roll_rad",
        "cmd_pitch_rad",
    ),
    "thrust per mass and command (m/s^2)": ("thrust_per_mass_m_s2", "cmd_thrust_per_mass_m_s2"),
    "altitude and desired altitude (m)": ("z_m", "pos_d_z_m"),
    "inner-loop inputs (m/s^3, rad/s^2)": (
        "u_thrust_m_s3",
        "u_roll_rad_s2",
        "u_pitch_rad_s2",
        "u_yaw_rad_s2",
    ),
}
"""Blueprint view name -> the onboard columns (`vehicle.onboard_log.ROW_COLUMNS`) it plots."""


class OnboardLogError(SimError, ValueError):
    """An onboard log that cannot be merged (one line naming the file and what is wrong)."""


@dataclass(frozen=True)
class OnboardLog:
    """One vehicle's onboard log, read: rows (n, ROW_SIZE) in time order, and its events;
    truncated: the .part of a run that did not close it."""

    sysid: int
    rows: np.ndarray
    events: tuple[tuple[float, str, str, str], ...]  # (t_s, kind, text, ULog level name)
    truncated: bool


def onboard_path(sysid: int) -> str:
    return f"cdf/uav/{sysid}/onboard"


def read_onboard_log(path: str | Path) -> OnboardLog:
    """A `vehicle-<sysid>.ulg` (or the `.part` of a killed run, up to its last whole message)."""
    from vehicle.onboard_log import read_onboard_ulog, sysid_of_name

    p = Path(path)
    sysid = sysid_of_name(p.name)
    if sysid is None:
        raise OnboardLogError(f"--onboard {p}: expected a file named vehicle-<sysid>.ulg")
    try:
        table = read_onboard_ulog(p)
    except OSError as exc:
        raise OnboardLogError(f"--onboard {p}: cannot read: {exc.strerror or exc}") from exc
    except ValueError as exc:
        raise OnboardLogError(f"--onboard {p}: {exc}") from exc
    if table.sysid != sysid:
        raise OnboardLogError(
            f"--onboard {p}: the log of vehicle {table.sysid} (MAV_SYS_ID), not of vehicle {sysid}"
        )
    if not len(table.rows):
        raise OnboardLogError(f"--onboard {p}: no logged steps")
    return OnboardLog(sysid, table.rows, table.events, p.name.endswith(".part"))


_RERUN_LEVELS = {"EMERGENCY": "CRITICAL", "ALERT": "CRITICAL", "CRITICAL": "CRITICAL",
                 "ERROR": "ERROR", "WARNING": "WARN", "DEBUG": "DEBUG"}  # fmt: skip
"""rerun's TextLog level of a ULog level (INFO for NOTICE, INFO and unknown ones)."""


def log_onboard(rec: rr.RecordingStream, logs: Sequence[OnboardLog]) -> int:
    """Send every log's series and events to the recording (columns); returns rows sent."""
    import rerun as rr

    from sim.view.pipeline import TIMELINE
    from vehicle.onboard_log import ROW_COLUMNS

    index = {name: i for i, name in enumerate(ROW_COLUMNS)}
    columns = sorted({c for cols in ONBOARD_VIEWS.values() for c in cols}, key=index.__getitem__)
    sent = 0
    for log in logs:
        base = onboard_path(log.sysid)
        ns = np.round(log.rows[:, 0] * 1e9).astype("timedelta64[ns]")
        time = rr.TimeColumn(TIMELINE, duration=ns)
        for name in columns:
            rr.send_columns(
                f"{base}/{name}",
                indexes=[time],
                columns=rr.Scalars.columns(scalars=log.rows[:, index[name]]),
                recording=rec,
            )
        sent += len(log.rows)
        if log.events:
            t = np.round(np.array([e[0] for e in log.events]) * 1e9).astype("timedelta64[ns]")
            rr.send_columns(
                f"{base}/events",
                indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                columns=rr.TextLog.columns(
                    text=[f"UAV {log.sysid} {e[1]}: {e[2]}" for e in log.events],
                    level=[_RERUN_LEVELS.get(e[3], "INFO") for e in log.events],
                ),
                recording=rec,
            )
    return sent


def merged_blueprint(plan: ViewPlan, sysids: Sequence[int]) -> rrb.Blueprint:
    """The fleet blueprint as a "flight" tab, and an "onboard" tab for the merged vehicles."""
    import rerun.blueprint as rrb

    from sim.view.pipeline import fleet_blueprint

    fleet = fleet_blueprint(plan)
    views: list[rrb.View] = [
        rrb.TimeSeriesView(
            name=name,
            origin="/",
            contents=[f"+ /{onboard_path(s)}/{c}" for s in sysids for c in cols],
        )
        for name, cols in ONBOARD_VIEWS.items()
    ]
    views.append(
        rrb.TextLogView(
            name="onboard events",
            origin="/",
            contents=[f"+ /{onboard_path(s)}/events" for s in sysids],
        )
    )
    onboard = rrb.Grid(*views, name="onboard")
    flight = fleet.root_container
    assert flight is not None
    flight.name = "flight"  # the title of its tab
    return rrb.Blueprint(rrb.Tabs(flight, onboard), collapse_panels=True)
