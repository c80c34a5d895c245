"""What a ground station on UDP loses of the fleet's frames (issue 13: MAVProxy's own log
lacked 8.4 % of the vehicles' frames).

    python -m tests.gcs_loss [--runs 2] [--speed 4] [--scenario sim/scenarios/case1.toml]

Each run flies the scenario on a fixed bus endpoint in real time (`--speed` simulated seconds
per wall second), starts a read-only `sim bridge` to a UDP port and MAVProxy (headless, its
stdin a pipe held open until the flight ends) on that port, then counts, in MAVProxy's
telemetry log, each vehicle's frames and the frames missing by MAVLink sequence number. One
JSON line per run (frames, missing, per cent, the kernel's UDP receive-buffer overflows
during the run from /proc/net/snmp, the bridge's stopped line), then the medians.

A campaign, not a test (`tests/e2e/test_mavproxy.py` is the short version in the suite): the
figures go in the README ("Delivery").
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from tests.e2e.test_mavproxy import sequence_gaps, tlog_by_vehicle
from tests.ports import tcp_port_accepts

REPO = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _udp_rcvbuf_errors() -> int:
    """RcvbufErrors of the kernel's UDP counters (datagrams dropped by full socket buffers)."""
    lines = [line.split() for line in Path("/proc/net/snmp").read_text().splitlines()]
    header, values = [row for row in lines if row[0] == "Udp:"][:2]
    return int(values[header.index("RcvbufErrors")])


def _wait_for_port(port: int, timeout_s: float = 120.0) -> None:
    if not tcp_port_accepts(port, timeout_s):
        raise SystemExit(f"error: no router on port {port} in {timeout_s} s")


def one_run(scenario: Path, speed: float, work: Path) -> dict[str, Any]:
    """Fly once with MAVProxy attached through a read-only bridge; the loss figures."""
    port, gcs_port = _free_port(), _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    py = sys.executable
    errors_before = _udp_rcvbuf_errors()
    run = subprocess.Popen(
        [py, "-m", "sim", "run", str(scenario), "--log-dir", str(work / "run"), "--bus",
         endpoint, "--realtime", "--speed", str(speed), "--no-figures", "--rerun", "off"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    _wait_for_port(port)
    bridge = subprocess.Popen(
        [py, "-m", "sim", "bridge", "--connect", endpoint, "--udp", f"127.0.0.1:{gcs_port}"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    tlog = work / "mav.tlog"
    mavproxy = subprocess.Popen(
        [py, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{gcs_port}",
         f"--logfile={tlog}", f"--state-basedir={work}"],
        cwd=work, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    run_out, _ = run.communicate(timeout=3600)
    assert mavproxy.stdin is not None
    mavproxy.stdin.close()  # end of input: MAVProxy shuts down
    mavproxy.wait(timeout=60)
    bridge.send_signal(2)
    bridge_out, _ = bridge.communicate(timeout=60)
    by_vehicle = tlog_by_vehicle(tlog, 10_000)
    frames = sum(len(m) for m in by_vehicle.values())
    missing = sum(sequence_gaps(m) for m in by_vehicle.values() if m)
    return {
        "run_exit": run.returncode,
        "outcome": (run_out.strip().splitlines() or [""])[-1][:100],
        "frames": frames,
        "missing": missing,
        "missing_pct": round(100.0 * missing / max(1, frames + missing), 3),
        "udp_rcvbuf_errors": _udp_rcvbuf_errors() - errors_before,
        "bridge": (bridge_out.strip().splitlines() or [""])[-1][:120],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.gcs_loss", description=__doc__)
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--speed", type=float, default=4.0)
    parser.add_argument("--scenario", type=Path, default=REPO / "sim/scenarios/case1.toml")
    args = parser.parse_args(argv)
    results = []
    for k in range(args.runs):
        with tempfile.TemporaryDirectory(prefix="cdf-gcs-loss-") as tmp:
            result = one_run(args.scenario.resolve(), args.speed, Path(tmp))
        results.append(result)
        print(json.dumps({"run": k + 1, **result}), flush=True)
    print(json.dumps({
        "median_missing_pct": statistics.median(r["missing_pct"] for r in results),
        "median_frames": statistics.median(r["frames"] for r in results),
    }))  # fmt: skip
    return 0 if all(r["run_exit"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
