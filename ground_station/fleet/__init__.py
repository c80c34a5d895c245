"""Flying a plan with the fleet over the bus: `python -m ground_station fly`.

- `missions`: the plan -> each vehicle's MISSION_ITEM_INT list (pure);
- `link`: one zenoh session + ONE MAVSDK instance (`raw://`) for the whole fleet;
- `procedure`: the flight procedure, a state machine driven by observations, with the
  simulation's clock gate;
- `status`: the live status on stderr.

`fly()` ties them together and writes DIR/ground_station.json.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fleet_wire.ids import one_network_refusal
from ground_station.fleet.errors import FleetInputError, FlightFailedError
from ground_station.fleet.link_loss import LinkLossConfig
from ground_station.fleet.procedure import FAULT_HOLD_S
from ground_station.fleet.supervision import SupervisionConfig, Supervisor, fleet_desired

if TYPE_CHECKING:
    from fleet_wire.bus_access import BusCredentials
    from fleet_wire.signing import SigningKey
    from ground_station.fleet.link import FleetLink
    from ground_station.fleet.missions import FlightPlan, MissionFrame

EXIT_OK = 0
EXIT_FAILED = 1
RESULT_FORMAT = "cdflight.ground_station/1"

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9a-fA-F:]+\]|[^/:\s]+):(\d{1,5})$")


def check_connect(endpoint: str) -> str:
    """A zenoh endpoint `tcp/HOST:PORT`; FleetInputError naming --connect otherwise."""
    m = _ENDPOINT.match(endpoint)
    if m is None or not 0 < int(m.group(3)) <= 65535:
        raise FleetInputError(
            f"--connect: expected a zenoh endpoint like tcp/127.0.0.1:7447, got {endpoint!r}"
        )
    return endpoint


def load_flight_plan(source: str | Path, mission_frame: MissionFrame = "global") -> FlightPlan:
    """The FlightPlan of a scenario .toml (planned now, A*, then verified as every loaded
    plan is: `ground_station.plan_verify`) or of a plan.json (verified by `load_plan`), the
    leaders' waypoints in `mission_frame` (`ground_station.fleet.missions`).
    A refused plan raises PlanVerificationError (exit 2) before anything is sent."""
    from ground_station.fleet.missions import flight_plan
    from ground_station.plan_io import load_plan, plan_alphas
    from ground_station.plan_verify import verify_plan

    path = Path(source)
    if path.suffix.lower() == ".toml":
        from ground_station.planner.planning import plan_deformation
        from ground_station.scenario import load_scenario
        from ground_station.trajectory import build_leader_trajectory

        scenario = load_scenario(path)
        result = plan_deformation(scenario, progress=False)
        trajectory = build_leader_trajectory(result, scenario)
        alphas = plan_alphas(scenario)
        verify_plan(scenario, trajectory, alphas).raise_if_refused(str(path))
    else:
        scenario, trajectory, doc = load_plan(path)
        alphas = np.asarray(doc["alphas"], dtype=np.float64)
    refusal = one_network_refusal(scenario.n_uavs, "the ground station")
    if refusal is not None:
        raise FleetInputError(f"{path}: {refusal}")
    return flight_plan(scenario, trajectory, alphas, mission_frame)


def _clean(value: Any) -> Any:
    """JSON-ready copy: NaN/inf floats -> None, tuples -> lists, int keys -> str."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.floating | np.integer):
        return _clean(value.item())
    return value


def _fmt(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.3f}"


def read_fleet_key(key_file: str | None) -> SigningKey | None:
    """The key of `--key-file` (None without one); FleetInputError naming the option."""
    if key_file is None:
        return None
    from fleet_wire.signing import SigningError, read_key_file

    try:
        return read_key_file(Path(key_file))
    except SigningError as exc:
        reason = str(exc).removeprefix("key file: ")
        raise FleetInputError(f"--key-file: {reason}") from None


def signing_report(link: FleetLink) -> dict[str, Any] | None:
    """ground_station.json's `signing` (None: no key): the key's id (never the key), the
    frames signed (uplink) and accepted or dropped (downlink, by verdict and by source)."""
    signer, verifier = link.uplink_signer, link.downlink_verifier
    if signer is None or verifier is None:
        return None
    return {
        "key_id": verifier.key_id,
        "uplink_signed": signer.signed,
        "uplink_unsignable": signer.unsignable,
        **verifier.counts(),
    }


def verdict(
    mission_complete: bool, failure: str | None, summary: dict[str, Any]
) -> tuple[bool, str]:
    """(ok, reason): ok when the mission completed and the summary is within bounds."""
    if failure:
        return False, failure
    if not mission_complete:
        return False, "mission not complete"
    dev = summary.get("max_deviation_m")
    if dev is None or dev > summary["delta_m"]:
        return False, f"max deviation {dev} m exceeds delta {summary['delta_m']} m"
    sep = summary.get("min_separation_m")
    if sep is None or sep < summary["required_separation_m"]:
        return False, (
            f"min separation {sep} m below 2 epsilon {summary['required_separation_m']} m"
        )
    if summary.get("nfz_violations", 0):
        return False, f"{summary['nfz_violations']} no-fly-zone violations"
    return True, "mission complete within bounds"


def fly(
    source: str,
    *,
    connect: str,
    log_dir: str | None = None,
    status: bool | None = None,
    timeout_s: float = 600.0,
    fault_hold_s: float = FAULT_HOLD_S,
    link_loss: LinkLossConfig | None = None,
    key_file: str | None = None,
    credentials: BusCredentials | None = None,
    namespace: str | None = None,
    mission_frame: MissionFrame = "global",
) -> int:
    """Fly a plan (or a scenario, planned first); returns the exit status (0 or 1).

    mission_frame: the frame of the leaders' waypoints ("global": GLOBAL_RELATIVE_ALT_INT
    with the scenario's home, "local": LOCAL_NED; `ground_station.fleet.missions`).

    The mission is supervised live (`ground_station.fleet.supervision`): a vehicle that
    disarms, leaves the mission, stops reporting or deviates beyond delta makes the ground
    station hold the whole formation, land it together fault_hold_s (clock s) later and exit
    1 with the vehicle and the cause (a line on stderr at once, `fault` in the report).

    key_file: the fleet's signing key (`fleet_wire.signing.read_key_file`): the link layer
    signs what MAVSDK sends and verifies and strips what the vehicles send
    (`ground_station.fleet.link_signing`); None: nothing is signed or verified.

    credentials: the ground station's own on an authenticated bus (`fleet_wire.bus_access`):
    the link logs in with them; None: the plain bus. namespace: the fleet's bus key prefix
    (`fleet_wire.bus`, `--namespace`); None: none.

    Raises FleetInputError / PlanFileError / ScenarioError (exit 2) and
    NoValidDeformationError (exit 3) before anything is sent.
    """
    from ground_station.fleet.link import FleetLink
    from ground_station.fleet.procedure import (
        Procedure,
        ProcedureConfig,
        abort_flight,
        run_procedure,
    )
    from ground_station.fleet.status import StatusConfig, StatusPrinter
    from ground_station.monitor import FleetMonitor
    from ground_station.plan_io import write_json_atomic

    check_connect(connect)
    key = read_fleet_key(key_file)
    if not (math.isfinite(timeout_s) and timeout_s > 0):
        raise FleetInputError(f"--timeout-s: expected a positive number, got {timeout_s!r}")
    if not (math.isfinite(fault_hold_s) and fault_hold_s > 0):
        raise FleetInputError(f"--fault-hold-s: expected a positive number, got {fault_hold_s!r}")
    wall0 = time.monotonic()
    plan = load_flight_plan(source, mission_frame)
    monitor = FleetMonitor(plan.monitor, plan.trajectory)
    config = ProcedureConfig(
        sysids=plan.sysids,
        leader_sysids=plan.leader_sysids,
        z_m=plan.z_m,
        duration_s=plan.duration_s,
        discovery_timeout_s=min(60.0, timeout_s),
        fault_hold_s=fault_hold_s,
        supervision=SupervisionConfig.for_link_loss(0.0 if link_loss is None else link_loss.loss),
    )
    procedure = Procedure(config)
    printer = StatusPrinter(
        StatusConfig(2.0 * plan.scenario.epsilon_m, plan.monitor.lambda_min), enabled=status
    )
    link = FleetLink(
        plan.sysids,
        connect,
        monitor,
        open_timeout_s=min(30.0, timeout_s),
        link_loss=link_loss,
        key=key,
        credentials=credentials,
        namespace=namespace,
    )
    supervisor = Supervisor(
        plan.sysids,
        plan.scenario.delta_m,
        config.supervision,
        fleet_desired(plan.monitor.sysids, monitor.desired_state),
    )
    link.state.supervisor = supervisor
    reported: list[Any] = []

    def on_tick(proc: Procedure, obs: Any) -> None:
        if proc.fault is not None and not reported:
            reported.append(proc.fault)
            f = proc.fault.fault
            print(
                f"fly: FAULT {f.reason}; holding the formation, landing it in "
                f"{config.fault_hold_s:g} s",
                file=sys.stderr,
                flush=True,
            )
        with link.changed:
            printer.update(proc, obs, link.state, monitor.status)

    try:
        try:
            link.open()
        except FlightFailedError as exc:
            procedure.fail(exc.reason)
            record = None
        else:
            record = run_procedure(
                link, plan, procedure, deadline_s=wall0 + timeout_s, on_tick=on_tick
            )
            if procedure.failure and procedure.failed_airborne:
                abort_flight(link, procedure)
        with link.changed:
            summary = monitor.summary()
            state = link.state
            finals = {
                s: {
                    "mode": v.mode,
                    "armed": v.armed,
                    "landed": v.landed,
                    "mission_state": v.mission_state,
                    "mission_item": v.mission_seq,
                    "position_enu_m": v.position_enu_m,
                }
                for s, v in state.vehicles.items()
            }
            events = list(state.events)
            frames_in = state.frames_in
            ticks = state.ticks
            ticks_rejected = state.ticks_rejected
            faults = [f.as_dict() for f in supervisor.faults]
            supervision_dropped = supervisor.dropped + state.dropped_messages
        ok, reason = verdict(procedure.mission_complete, procedure.failure, summary)
        sched = procedure.schedule
        doc: dict[str, Any] = {
            "format": RESULT_FORMAT,
            "source": str(source),
            "scenario": plan.scenario.name,
            "vehicles": len(plan.sysids),
            "connect": connect,
            "ok": ok,
            "reason": reason,
            "mission_complete": procedure.mission_complete,
            "failure": procedure.failure,
            "summary": summary,
            "final_position_error_m": None if record is None else record.final_position_error_m,
            "upload_wall_time_s": None if record is None else record.upload_wall_time_s,
            "verify_wall_time_s": None if record is None else record.verify_wall_time_s,
            "fence_upload_wall_time_s": None if record is None else record.fence_upload_wall_time_s,
            "fence_verify_wall_time_s": None if record is None else record.fence_verify_wall_time_s,
            "fence_items": len(plan.fence),
            "discovery_wall_time_s": None if record is None else record.discovery_wall_time_s,
            "command_wall_s": {} if record is None else record.command_wall_s,
            "gate": {
                "used": procedure.gate,
                "honoured": procedure.gate_honoured,
                "k1": sched.k1,
                "t_k1_s": sched.t_k1_s,
                "start_at_s": procedure.start_at_s,
                "mission_end_s": sched.mission_end_s,
                "k2": sched.k2,
                "t_k2_s": sched.t_k2_s,
            },
            "phases": procedure.timeline,
            "wall_time_s": time.monotonic() - wall0,
            "final": finals,
            "events": events,
            "frames_in": frames_in,
            "frames_out": link.frames_out,
            "dropped_inputs": link.wire_decoder.counts.as_dict(),
            "signing": signing_report(link),
            "link_loss": None
            if link_loss is None or not link_loss.active
            else {
                **link_loss.__dict__,
                "uplink": link.uplink_loss.counts.as_dict(),
                "downlink": link.downlink_loss.counts.as_dict(),
            },
            "retries": {
                "policy": dataclasses.asdict(link.retry),
                "asked_again": dict(link.retries),
                "done_by_telemetry": dict(link.retried_as_done),
            },
            "clock_ticks": ticks,
            "clock_ticks_rejected": ticks_rejected,
            "fault": None if procedure.fault is None else procedure.fault.as_dict(),
            "faults": faults,
            "supervision": {
                "enabled": config.supervise,
                "fault_hold_s": config.fault_hold_s,
                **dataclasses.asdict(config.supervision),
                "dropped_reports": supervision_dropped,
                "pace_limit_updates": link.pace_limit_updates,
                "max_lag_steps": link.max_lag_steps,
                "max_lag_seen_steps": link.max_lag_seen_steps,
                "world_step_at_fault_pause": link.fault_world_step,
            },
        }
        if log_dir is not None:
            write_json_atomic(Path(log_dir) / "ground_station.json", _clean(doc))
        line = (
            f"fly: {'OK' if ok else 'FAILED'} ({reason}); {len(plan.sysids)} UAVs, "
            f"upload {_fmt(None if record is None else record.upload_wall_time_s)} s wall, "
            f"max deviation {_fmt(summary['max_deviation_m'])} m "
            f"(delta {plan.scenario.delta_m:g}), "
            f"min separation {_fmt(summary['min_separation_m'])} m, "
            f"nfz violations {summary['nfz_violations']}"
        )
        print(line, flush=True)
        if not ok:
            print(f"error: {reason}", file=sys.stderr, flush=True)
        sys.stdout.flush()
        sys.stderr.flush()
        return EXIT_OK if ok else EXIT_FAILED
    finally:
        link.close()
