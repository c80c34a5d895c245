"""Fleet samples: every vehicle's position at one time stamp (pure, no I/O).

Each vehicle reports its position (LOCAL_POSITION_NED, converted to the paper frame: x east,
y north, z up, metres from home) stamped with its time_boot_ms, the fleet's shared simulated
clock. In lockstep every vehicle reports at the same instants, so reports are grouped by
their time stamp; a group that holds every vehicle of `sysids` is a *fleet sample*: the time
stamp t_s and the (N, 3) positions in `sysids` order. The ground station's monitor, the
recorder, the rerun view and the launcher's telemetry all group with `FleetSampler`.

Eviction rule (the only one): a time stamp is *pending* while some vehicle's report of it
is missing.

1. When a stamp completes, every pending stamp older than it is dropped: each vehicle's
   reports arrive in order (one publisher per key, zenoh keeps a key's order), so a vehicle
   that has reported the newer stamp will never report the older one; those stamps have
   lost a report for good.
2. At most `max_pending_stamps` stamps are pending: a report leaving one stamp too many
   pending drops the oldest pending stamp (possibly its own, if it is the oldest), so that
   reports stamped with ever new times (a lossy link never completing a sample, a fault, a
   forgery) cannot grow memory without end.

Every dropped stamp is counted in `dropped_stamps`. A vehicle's repeated report of a pending
stamp replaces the earlier one. A report of a stamp already completed (or dropped) opens a
new pending stamp like any other.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]

MAX_PENDING_STAMPS = 64
"""Default bound of rule 2: 6.4 s of 10 Hz telemetry waiting for a late vehicle."""


class FleetSample(NamedTuple):
    """Every vehicle's position at one time stamp."""

    t_s: float
    """The reports' time stamp (s of the fleet's clock)."""
    positions_enu_m: FloatArray
    """(N, 3) positions (m, paper frame x east, y north, z up), rows in `sysids` order."""


class FleetSampler:
    """Position reports in, fleet samples out (eviction rule in the module docstring).

    sysids: the vehicles a fleet sample holds, in the order of its rows (leaders first in
    the fleet's convention); reports of any other vehicle are ignored.
    max_pending_stamps: the bound of rule 2 (>= 1).
    """

    def __init__(self, sysids: Iterable[int], max_pending_stamps: int = MAX_PENDING_STAMPS) -> None:
        self.sysids = tuple(sysids)
        if max_pending_stamps < 1:
            raise ValueError(f"max_pending_stamps must be >= 1 (got {max_pending_stamps})")
        self.max_pending_stamps = int(max_pending_stamps)
        self._members = frozenset(self.sysids)
        self._pending: dict[float, dict[int, Vec3]] = {}
        self.dropped_stamps = 0
        """Stamps dropped incomplete (rules 1 and 2)."""
        self.samples = 0
        """Fleet samples completed."""

    @property
    def pending_stamps(self) -> int:
        """Stamps waiting for some vehicle's report."""
        return len(self._pending)

    def add(self, sysid: int, t_s: float, position_enu_m: Vec3) -> FleetSample | None:
        """One report of vehicle `sysid` stamped t_s (s); the fleet sample it completed, or
        None (an unknown vehicle, or some vehicle's report of t_s still missing)."""
        if sysid not in self._members:
            return None
        pending = self._pending
        group = pending.setdefault(t_s, {})
        group[sysid] = position_enu_m
        if len(group) < len(self.sysids):
            if len(pending) > self.max_pending_stamps:  # rule 2
                del pending[min(pending)]
                self.dropped_stamps += 1
            return None
        del pending[t_s]
        older = [t for t in pending if t < t_s]  # rule 1
        for t in older:
            del pending[t]
        self.dropped_stamps += len(older)
        self.samples += 1
        positions = np.array([group[s] for s in self.sysids], dtype=np.float64)
        return FleetSample(t_s, positions)
