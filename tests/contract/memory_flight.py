"""The in-process run's world in miniature, for the in-memory link's contract tests.

`fly(host, config, missions)` flies a `VehicleHost` with the bus ground station's
`Procedure` on the in-memory link (`ground_station.fleet.memory_link.MemoryShell`), as
`sim.run.inprocess.fly_in_process` does: at t = 0 every vehicle heard once, then the ground
station's set-up with the clock held; then 0.1 s clock steps of five 0.02 s substeps while the
link's clock runs, each followed by the ground station's turn. `deliver(sysid, frame)`
decides whether a ground station frame reaches its vehicle (False: lost, no answer) and
`hear(sysid, t_s)` whether the vehicle's step telemetry reaches the ground station;
`rewrite(sysid, frame)` may change a frame on its way (a corrupted transfer).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence

from fleet_wire.clock import step_time_s
from fleet_wire.mavlink import MavlinkCodec, MavlinkMessage
from fleet_wire.mission_items import MissionItemInt
from ground_station.fleet.memory_link import MemoryLink, MemoryLinkConfig, MemoryShell
from ground_station.fleet.procedure import Procedure, ProcedureConfig
from vehicle.host import VehicleHost


@dataclasses.dataclass
class Flight:
    """What the ground side sent (decoded, by destination; raw in order), the number of
    clock steps flown and the ground station (its link and procedure)."""

    sent: dict[int, list[MavlinkMessage]]
    raw: list[tuple[int, bytes]]
    steps: int
    ground: MemoryShell

    @property
    def procedure(self) -> Procedure:
        return self.ground.procedure

    @property
    def link(self) -> MemoryLink:
        return self.ground.link


def procedure_config(
    sysids: Sequence[int], leaders: Sequence[int], duration_s: float, **overrides: float
) -> ProcedureConfig:
    """The in-process run's procedure settings (`sim.run.inprocess.in_process_fleet`): the bus
    ground station's defaults, z = 10 m, without the live supervision."""
    return ProcedureConfig(
        sysids=tuple(sysids),
        leader_sysids=tuple(leaders),
        z_m=10.0,
        duration_s=duration_s,
        supervise=False,
        **overrides,  # type: ignore[arg-type]
    )


def fly(
    host: VehicleHost,
    config: ProcedureConfig,
    missions: Mapping[int, Sequence[MissionItemInt]],
    fence: Sequence[MissionItemInt] = (),
    *,
    max_t_s: float = 120.0,
    deliver: Callable[[int, bytes], bool] = lambda sysid, data: True,
    hear: Callable[[int, float], bool] = lambda sysid, t_s: True,
    rewrite: Callable[[int, bytes], bytes] = lambda sysid, frame: frame,
) -> Flight:
    parser = MavlinkCodec(0, 0)
    sent: dict[int, list[MavlinkMessage]] = {s: [] for s in host.sysids}
    raw: list[tuple[int, bytes]] = []

    def to_vehicle(sysid: int, frame: bytes, t_s: float) -> bytes:
        frame = rewrite(sysid, frame)
        raw.append((sysid, frame))
        sent[sysid] += parser.decode(frame)
        return host.receive(sysid, frame, t_s) if deliver(sysid, frame) else b""

    link = MemoryLink(MemoryLinkConfig(tuple(host.sysids)), to_vehicle)
    ground = MemoryShell(link, Procedure(config), missions, fence)
    for sysid, data in host.keepalive().items():
        link.receive(sysid, data)
    ground.turn()
    step = 0
    while ground.flying and link.clock_running and host.t_s < max_t_s:
        step += 1
        t_end = step_time_s(step)
        link.tick(step, t_end)
        out: dict[int, bytes] = {}
        for j in range(1, 6):
            t = t_end if j == 5 else round(host.t_s + 0.02, 9)
            for sysid, data in host.step(t).items():
                out[sysid] = out.get(sysid, b"") + data
        for sysid, data in out.items():
            if hear(sysid, t_end):
                link.receive(sysid, data)
        ground.turn()
    return Flight(sent, raw, step, ground)


def gate(
    host: VehicleHost,
    config: ProcedureConfig,
    missions: Mapping[int, Sequence[MissionItemInt]],
    fence: Sequence[MissionItemInt] = (),
) -> Flight:
    """Only t = 0: every vehicle heard once, then the ground station's set-up (the clock
    held), each frame answered at once by its vehicle."""
    return fly(host, config, missions, fence, max_t_s=0.0)
