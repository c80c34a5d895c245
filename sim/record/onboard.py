"""Onboard logs merged into a replay (`python -m sim replay RUN.mcap --onboard FILE...`).

A vehicle's onboard log (`vehicle-<sysid>.mcap`, `vehicle.onboard_log`) holds what never
crosses the link: the 14-state, the autopilot's desired state, the outer loop's command and
the inner loop's inputs at the 50 Hz control rate, and every autopilot event. A replay that
is given these files adds them to the rerun recording it rebuilds from the bus record, on the
same `sim_time` timeline (both use simulated time since the run's start), and lays them out in
a second blueprint tab, "onboard":

| entity | what (units) |
|---|---|
| `cdf/uav/<sysid>/onboard/<column>` | one scalar series per column of `ONBOARD_VIEWS` |
| `cdf/uav/<sysid>/onboard/events` | the autopilot's events (mode changes, items, rejections) |

Foxglove opens the bus record and the onboard logs together natively (several MCAP files
at once); this is the same merge for rerun.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sim.errors import SimError
from sim.record.mcap_io import McapFileError, read_record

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

_NAME = re.compile(r"vehicle-(\d+)\.mcap(\.part)?$")


class OnboardLogError(SimError, ValueError):
    """An onboard log that cannot be merged (one line naming the file and what is wrong)."""


@dataclass(frozen=True)
class OnboardLog:
    """One vehicle's onboard log, read: rows (n, ROW_SIZE) in time order, and its events."""

    sysid: int
    rows: np.ndarray
    events: tuple[tuple[float, str, str], ...]  # (t_s, kind, text)
    truncated: bool


def onboard_path(sysid: int) -> str:
    return f"cdf/uav/{sysid}/onboard"


def read_onboard_log(path: str | Path) -> OnboardLog:
    """A `vehicle-<sysid>.mcap` (or the `.part` of a killed run, up to its last chunk)."""
    from vehicle.onboard_log import decode_rows, events_topic, state_topic

    p = Path(path)
    match = _NAME.search(p.name)
    if match is None:
        raise OnboardLogError(f"--onboard {p}: expected a file named vehicle-<sysid>.mcap")
    sysid = int(match.group(1))
    try:
        record = read_record(p)
    except McapFileError as exc:
        raise OnboardLogError(f"--onboard {p}: {exc}") from exc
    except OSError as exc:
        raise OnboardLogError(f"--onboard {p}: cannot read: {exc.strerror or exc}") from exc
    state, events_key = state_topic(sysid), events_topic(sysid)
    blocks: list[np.ndarray] = []
    events: list[tuple[float, str, str]] = []
    for m in record.messages:
        if m.topic == state:
            try:
                blocks.append(decode_rows(bytes(m.data)))
            except ValueError as exc:
                raise OnboardLogError(f"--onboard {p}: {exc}") from exc
        elif m.topic == events_key:
            try:
                doc = json.loads(m.data)
                events.append((float(doc["t_s"]), str(doc["kind"]), str(doc.get("text", ""))))
            except (ValueError, KeyError, TypeError) as exc:
                raise OnboardLogError(f"--onboard {p}: bad event message ({exc})") from exc
    if not blocks:
        raise OnboardLogError(f"--onboard {p}: no {state} messages (not vehicle {sysid}'s log)")
    rows = np.concatenate(blocks)
    rows = rows[np.argsort(rows[:, 0], kind="stable")]
    return OnboardLog(sysid, rows, tuple(events), not record.complete)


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
                    text=[f"UAV {log.sysid} {kind}: {text}" for _, kind, text in log.events],
                    level=["WARN" if kind == "rejected" else "INFO" for _, kind, _ in log.events],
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
