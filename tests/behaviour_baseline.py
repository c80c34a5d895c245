"""A record of what the stack does, to prove that a refactor keeps it (issue 12, point 11).

    python -m tests.behaviour_baseline record --out F.json [--scenarios case1,case2]
        [--modes in-process,bus] [--mission-frame local|global]
    python -m tests.behaviour_baseline compare BEFORE.json AFTER.json

`record` flies each scenario in each mode (`python -m sim run SCENARIO --log-dir D
--no-figures --no-status --rerun off`, in-process with `--telemetry-digest`) and keeps, per
run: the deterministic figures of summary.json (separation, deviation, clearance, mission
times, failsafes, the telemetry digests), and a digest of every decoded MCAP channel (the
`cdf/uav/...`, `cdf/fleet/...` and `cdf/events` topics) per `BUCKET_S` of simulated time: the
SHA-256 of (t_ns, data) of its messages in file order, or for `cdf/events` of the sorted
messages (STATUSTEXTs at one instant arrive in wall-time order). t_ns is the simulated time,
log_time - the run's epoch recorded in the file (`sim.record.mcap_io`, "Time base": 0 in a
record from before the epoch), so that runs with different epochs compare. Raw channels
(`cdf/mav/...`, `cdf/sim/...`) are left out: their log time of the ground station's and the
clock's samples is the last tick seen, which zenoh may deliver after the frames it caused
(`sim.record.topics`).

`tests/baselines/behaviour-67beacc.json` is the record at the start of issue 12 (the layout
refactor): recorded twice at 67beacc, 0 differences between the two (2.6 min each). It
predates global-frame missions, so `record` flies `--mission-frame local` by default (the
global default moves waypoints by up to 5.6 mm, which changes every digest).
`tests/baselines/behaviour-a23f397.json` is the record at the end of issue 13 (global-frame
missions, ATTITUDE pitch in FRD/NED, PX4 parameters, case 2's walker-aware merging), flown
with `--mission-frame global`: the one to compare a later refactor with (`record
--mission-frame global`).

`compare` prints one line per difference and exits 1 if there is any. A run's tail (after
the fleet has landed, until the stop the launcher requests once everything is down) depends
on wall time, so channels are compared up to the last bucket that ends before both runs'
last landing (`mission_end_s` + the landing, taken as the earlier of the two runs' ends).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
BUCKET_S = 10.0
"""Simulated-time bucket of the channel digests (s)."""
SUMMARY_KEYS = (
    "vehicles", "delta_m", "required_separation_m", "max_deviation_m", "min_separation_m",
    "min_nfz_clearance_m", "nfz_violations", "mission_complete", "mission_start_s",
    "mission_end_s", "final_position_error_m", "failsafes", "telemetry_digest",
    "telemetry_digest_mission",
)  # fmt: skip
"""summary.json's figures that do not depend on wall time."""
DECODED_PREFIXES = ("cdf/uav/", "cdf/fleet/", "cdf/events")
UNORDERED_TOPICS = ("cdf/events",)


def fly(scenario: str, mode: str, out: Path, mission_frame: str = "local") -> dict[str, Any]:
    """One run's record (module doc)."""
    cmd = [sys.executable, "-m", "sim", "run", str(REPO / "sim" / "scenarios" / f"{scenario}.toml"),
           "--log-dir", str(out), "--no-figures", "--no-status", "--rerun", "off",
           "--mission-frame", mission_frame]  # fmt: skip
    if mode == "in-process":
        cmd += ["--in-process", "--telemetry-digest"]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{scenario} {mode}: exit {proc.returncode}\n{proc.stdout}{proc.stderr}")
    summary = json.loads((out / "summary.json").read_text())
    end_s, channels = channel_digests(out / "run.mcap")
    return {
        "summary": {k: summary.get(k) for k in SUMMARY_KEYS},
        "decoded_end_s": end_s,
        "channels": channels,
    }


def channel_digests(path: Path) -> tuple[float, dict[str, dict[str, str]]]:
    """(the last decoded message's simulated time in s, topic -> bucket -> digest) of a run's
    MCAP (module doc): the same for two runs that differ only in their epochs."""
    from sim.record.mcap_io import read_record

    buckets: dict[str, dict[int, list[bytes]]] = defaultdict(lambda: defaultdict(list))
    end_ns = 0
    rec = read_record(path)
    epoch_ns = rec.epoch_ns
    for m in rec.messages:
        if not m.topic.startswith(DECODED_PREFIXES):
            continue
        t_ns = m.log_time_ns - epoch_ns  # simulated
        end_ns = max(end_ns, t_ns)
        k = int(t_ns // int(BUCKET_S * 1e9))
        buckets[m.topic][k].append(t_ns.to_bytes(8, "little") + m.data)
    channels: dict[str, dict[str, str]] = {}
    for topic, by_bucket in sorted(buckets.items()):
        digests = {}
        for k, items in sorted(by_bucket.items()):
            if topic in UNORDERED_TOPICS:
                items = sorted(items)
            h = hashlib.sha256()
            for item in items:
                h.update(len(item).to_bytes(4, "little") + item)
            digests[str(k)] = h.hexdigest()[:16]
        channels[topic] = digests
    return end_ns / 1e9, channels


def record(
    scenarios: list[str], modes: list[str], out_file: Path, mission_frame: str = "local"
) -> int:
    from importlib.metadata import version

    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True,
                          text=True).stdout.strip()  # fmt: skip
    doc: dict[str, Any] = {"commit": head, "zenoh": version("eclipse-zenoh"), "runs": {}}
    with tempfile.TemporaryDirectory(prefix="baseline-") as tmp:
        for scenario in scenarios:
            for mode in modes:
                name = f"{scenario}/{mode}"
                doc["runs"][name] = fly(scenario, mode, Path(tmp) / scenario / mode, mission_frame)
                s = doc["runs"][name]["summary"]
                print(f"{name}: separation {s['min_separation_m']}, deviation "
                      f"{s['max_deviation_m']}, {len(doc['runs'][name]['channels'])} channels",
                      flush=True)  # fmt: skip
    out_file.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    return 0


def compare(before_file: Path, after_file: Path) -> int:
    before = json.loads(before_file.read_text())["runs"]
    after = json.loads(after_file.read_text())["runs"]
    differences: list[str] = []
    for name in sorted(set(before) | set(after)):
        if name not in before or name not in after:
            differences.append(f"{name}: only in {'after' if name in after else 'before'}")
            continue
        b, a = before[name], after[name]
        for key in SUMMARY_KEYS:
            if b["summary"].get(key) != a["summary"].get(key):
                differences.append(f"{name}: summary {key}: {b['summary'].get(key)!r} -> "
                                   f"{a['summary'].get(key)!r}")  # fmt: skip
        last = int(min(b["decoded_end_s"], a["decoded_end_s"]) // BUCKET_S)  # incomplete
        for topic in sorted(set(b["channels"]) | set(a["channels"])):
            cb, ca = b["channels"].get(topic, {}), a["channels"].get(topic, {})
            for k in sorted({int(x) for x in cb} | {int(x) for x in ca}):
                if k < last and cb.get(str(k)) != ca.get(str(k)):
                    t0 = k * BUCKET_S
                    differences.append(f"{name}: {topic} differs in {t0:g}..{t0 + BUCKET_S:g} s")
                    break
    for line in differences:
        print(line)
    print(f"{len(differences)} differences over {len(set(before) | set(after))} runs")
    return 1 if differences else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.behaviour_baseline")
    sub = parser.add_subparsers(dest="cmd", required=True)
    rec = sub.add_parser("record")
    rec.add_argument("--out", type=Path, required=True)
    rec.add_argument("--scenarios", default="case1,case2")
    rec.add_argument("--modes", default="in-process,bus")
    rec.add_argument("--mission-frame", choices=("local", "global"), default="local")
    cmp_ = sub.add_parser("compare")
    cmp_.add_argument("before", type=Path)
    cmp_.add_argument("after", type=Path)
    args = parser.parse_args(argv)
    if args.cmd == "record":
        scenarios, modes = args.scenarios.split(","), args.modes.split(",")
        return record(scenarios, modes, args.out, args.mission_frame)
    return compare(args.before, args.after)


if __name__ == "__main__":
    sys.exit(main())
