"""Two fleets on one router (issue 13, point 7): `sim run --namespace` puts each fleet's keys
under its own bus prefix, the second fleet's world joins the first's router
(`--router-connect`), both fly to completion at once, in lockstep, without crosstalk; the
samples declare their zenoh encoding."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.bus_runs import free_endpoint
from tests.scenarios_small import small_scenario_toml

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[2]
TIMEOUT_S = 900


def _launch(
    scenario: Path, out: Path, endpoint: str, namespace: str, *extra: str
) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "sim", "run", str(scenario), "--log-dir", str(out),
           "--bus", endpoint, "--namespace", namespace, "--no-figures", "--no-status",
           "--rerun", "off", *extra]  # fmt: skip
    return subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


class _RawSubscriber:
    """A plain zenoh client (no namespace) of the shared router, subscribed to `**`: every
    key it sees as it travels, and the encodings seen per key."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        from fleet_wire.bus import session_config

        self.lock = threading.Lock()
        self.encodings: dict[str, set[str]] = {}
        self.session = zenoh.open(session_config(mode="client", connect=(endpoint,)))
        self.sub = self.session.declare_subscriber("**", self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        with self.lock:
            self.encodings.setdefault(str(sample.key_expr), set()).add(str(sample.encoding))

    def close(self) -> dict[str, set[str]]:
        self.sub.undeclare()  # type: ignore[no-untyped-call]
        self.session.close()  # type: ignore[no-untyped-call]
        with self.lock:
            return dict(self.encodings)


def _vehicle_out_streams(path: Path) -> dict[str, tuple[int, int]]:
    """Per vehicle out topic of an MCAP: (frames, sequence gaps); a second fleet's frames on
    the same key (same sysids, same flight) would show as gaps (repeated sequence numbers)."""
    from pymavlink.dialects.v20 import common as mav

    from sim.record.mcap_io import read_messages

    parsers: dict[str, mav.MAVLink] = {}
    last: dict[str, int] = {}
    frames: dict[str, int] = {}
    gaps: dict[str, int] = {}
    for m in read_messages(path):
        if not (m.topic.startswith("cdf/mav/") and m.topic.endswith("/out")):
            continue
        parser = parsers.setdefault(m.topic, mav.MAVLink(None))
        for msg in parser.parse_buffer(m.data) or []:
            seq = msg.get_seq()
            frames[m.topic] = frames.get(m.topic, 0) + 1
            if m.topic in last:
                gaps[m.topic] = gaps.get(m.topic, 0) + (seq - last[m.topic] - 1) % 256
            last[m.topic] = seq
    return {t: (frames[t], gaps.get(t, 0)) for t in frames}


def test_two_namespaced_fleets_share_one_router_without_crosstalk(tmp_path: Path) -> None:
    scenario = tmp_path / "small.toml"
    scenario.write_text(small_scenario_toml())
    ep_a, ep_b = free_endpoint(), free_endpoint()
    out_a, out_b = tmp_path / "fleetA", tmp_path / "fleetB"
    # Fleet A paced (its flight takes ~40 s of wall time), fleet B in plain lockstep (~10 s),
    # both started at once: B flies while A's router is up, and ends first (a raw subscriber
    # on A's router sees B only while B's router is connected to it).
    launcher_a = _launch(scenario, out_a, ep_a, "fleetA", "--realtime", "--speed", "2")
    launchers = [launcher_a]
    raw: _RawSubscriber | None = None
    seen: dict[str, set[str]] = {}
    try:
        # fleet B: the same scenario (the same sysids), its world's router joins A's
        launcher_b = _launch(scenario, out_b, ep_b, "fleetB", "--router-connect", ep_a)
        launchers.append(launcher_b)
        raw = _RawSubscriber(ep_a)  # blocks until A's world (the shared router) is up
        _, err_b = launcher_b.communicate(timeout=TIMEOUT_S)
        assert launcher_b.returncode == 0, err_b[-4000:]
        _, err_a = launcher_a.communicate(timeout=TIMEOUT_S)
        assert launcher_a.returncode == 0, err_a[-4000:]
    finally:
        if raw is not None:
            seen = raw.close()
        for launcher in launchers:
            if launcher.poll() is None:
                launcher.kill()
                launcher.wait()
    for out, namespace in ((out_a, "fleetA"), (out_b, "fleetB")):
        summary = json.loads((out / "summary.json").read_text())
        n = summary["vehicles"]
        assert summary["mission_complete"] is True, (namespace, summary.get("failure"))
        assert summary["bus_namespace"] == namespace
        assert summary["max_deviation_m"] <= summary["delta_m"]
        assert summary["min_separation_m"] >= summary["required_separation_m"]
        assert summary["nfz_violations"] == 0
        assert summary["final_position_error_m"] <= summary["delta_m"]
        assert summary["incomplete_position_groups"] == 0
        # each record holds its own fleet's frames only: n streams, none with a repeated
        # or missing sequence number (the other fleet flies the same sysids the same way)
        streams = _vehicle_out_streams(out / "run.mcap")
        assert set(streams) == {f"cdf/mav/{s}/out" for s in range(1, n + 1)}
        assert not any(gaps for _, gaps in streams.values()), streams
        assert "(0 sequence gaps)" in (out / "recorder.log").read_text()
    # on the wire: both prefixes, nothing un-prefixed, the declared encodings
    assert seen, "the raw subscriber saw nothing"
    assert not [k for k in seen if not k.startswith(("fleetA/cdf/", "fleetB/cdf/"))]
    for ns in ("fleetA", "fleetB"):
        assert seen[f"{ns}/cdf/mav/1/out"] == {"application/mavlink2"}, seen
        assert seen[f"{ns}/cdf/sim/clock"] == {"application/cdf-clock"}, seen
        assert seen[f"{ns}/cdf/mav/1/in"] == {"application/mavlink2"}, seen
