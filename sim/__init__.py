"""The simulation and tooling around the flight software: one sub-package per process or mode.

Layers, from the top down; a module imports only from its own layer or the layers below it
(`tests/contract/test_import_boundaries.py` checks this, and that there is no cycle):

- `sim.cli` (`python -m sim ...`): parses a command line and calls one of the below.
- tools: `sim.fuzz`, `sim.reliability` (campaigns), `sim.bench` and `sim.bench_flight`
  (benchmarks), `sim.bridge`
  (the UDP bridge process: any MAVLink ground station sees the fleet).
- `sim.run`: a whole run (`sim run`): the run folder's files and metrics, the launcher that
  starts and supervises the processes on the bus, the in-process run without a bus, and what
  the launcher learns from the bus (`sim.run.telemetry`).
- `sim.record`: the flight record: topics and schemas, MCAP I/O, the recorder process
  (`sim record`), replay of a record into rerun and tlog (`sim replay`), onboard logs.
- `sim.view`: rerun: the view pipeline (bus samples -> a rerun recording, the static scene and
  the blueprint) and the live view process (`sim view`).
- `sim.world`: the world process (`sim world`): the zenoh router, the lockstep clock, people.
- `sim.bus`: the zenoh shells every sim process shares (sessions, signals, addresses) and the
  signing verdicts of bus samples.
- base: `sim.errors` (the `SimError` root; no sim imports). The ready lines between the
  launcher and its children are `fleet_wire.readiness` (the vehicle host writes one too).

`sim` may import `ground_station`, `vehicle` and `fleet_wire`; none of them imports `sim`.
"""
