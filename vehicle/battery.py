"""A simple battery model driven by the thrust: what SYS_STATUS and BATTERY_STATUS report and
what the low-battery failsafe reads (pure, vectorised over a host's vehicles).

Model (one LiPo pack per vehicle, `BatteryParams`):

- Current: i = idle_current_a + hover_current_a * (T / T_hover) ** 1.5 while the motors run
  (thrust T > 0; momentum theory: rotor power grows as thrust^1.5), idle_current_a alone
  when they are off (the avionics). T_hover is the vehicle's weight (mass * g).
- Charge: coulomb counting, consumed_mah += i * dt / 3.6; remaining = 1 - consumed /
  capacity, clamped to [0, 1] (PX4 estimates it from voltage and consumed charge; here the
  consumed charge is exact, so it is the estimate).
- Energy: cells * the open-circuit voltage integrated over the charge drawn (no sag loss).
- Voltage: cells * (open-circuit voltage of the remaining charge, piecewise linear between
  `OCV_CURVE` points: 4.20 V full, 3.50 V empty) - i * internal_resistance_ohm (sag).
- Charge state: OK, LOW below low_threshold (PX4 BAT_LOW_THR, 15 %), CRITICAL below
  critical_threshold (BAT_CRIT_THR, 7 %), EMERGENCY below emergency_threshold
  (BAT_EMERGEN_THR, 5 %): BatteryParams' values for every pack at the start, then each
  vehicle's own (`BatteryBank.set_thresholds`, a ground station's PARAM_SET of the BAT_*_THR
  parameters, `vehicle.parameters`). The host tells the autopilot each change
  (`vehicle.autopilot.Autopilot.battery_state`): LOW is a warning, CRITICAL and below land
  in place (PX4 COM_LOW_BAT_ACT = 2, "land at critical") and refuse arming.

Defaults: a 4S 5000 mAh pack, 10 A at hover for the default 1.5 kg airframe (about 150 W):
about 28 minutes of hover to the critical level, so the fleet's missions (a few minutes)
never reach it; a test with a small capacity does.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from vehicle.errors import VehicleConfigError

OCV_CURVE: tuple[tuple[float, float], ...] = (
    (0.0, 3.50),
    (0.05, 3.60),
    (0.10, 3.68),
    (0.20, 3.73),
    (0.50, 3.82),
    (0.80, 3.98),
    (0.95, 4.12),
    (1.0, 4.20),
)
"""(remaining fraction, open-circuit cell voltage V) of a LiPo cell, ascending."""


_NONE: NDArray[np.intp] = np.zeros(0, dtype=np.intp)


def _ocv(remaining: float) -> float:
    """Open-circuit cell voltage (V) of a remaining fraction (`OCV_CURVE`, linear between)."""
    x0, y0 = OCV_CURVE[0]
    for x1, y1 in OCV_CURVE[1:]:
        if remaining <= x1:
            return y0 + (y1 - y0) * (remaining - x0) / (x1 - x0)
        x0, y0 = x1, y1
    return OCV_CURVE[-1][1]


def _ocv_mean(a: float, b: float) -> float:
    """Mean open-circuit cell voltage (V) over remaining fractions a < b (exact for the
    piecewise-linear curve: trapezoids between the breakpoints within [a, b])."""
    xs = [a] + [x for x, _ in OCV_CURVE if a < x < b] + [b]
    area = sum(0.5 * (_ocv(x0) + _ocv(x1)) * (x1 - x0) for x0, x1 in itertools.pairwise(xs))
    return area / (b - a)


# Charge states (the values of MAVLink's MAV_BATTERY_CHARGE_STATE).
CHARGE_OK = 1
CHARGE_LOW = 2
CHARGE_CRITICAL = 3
CHARGE_EMERGENCY = 4


@dataclass(frozen=True)
class BatteryParams:
    """One pack (see the module docstring for the model)."""

    capacity_mah: float = 5000.0
    cells: int = 4
    hover_current_a: float = 10.0
    idle_current_a: float = 0.5
    internal_resistance_ohm: float = 0.02
    low_threshold: float = 0.15
    critical_threshold: float = 0.07
    emergency_threshold: float = 0.05
    initial_remaining: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not math.isfinite(value) or value < 0.0:
                raise VehicleConfigError(f.name, value, "must be a finite number >= 0")
        if self.capacity_mah <= 0.0:
            raise VehicleConfigError("capacity_mah", self.capacity_mah, "must be > 0")
        if not isinstance(self.cells, int) or not 1 <= self.cells <= 10:
            raise VehicleConfigError("cells", self.cells, "must be a whole number 1..10")
        if not (
            0.0 <= self.emergency_threshold <= self.critical_threshold <= self.low_threshold < 1.0
        ):
            raise VehicleConfigError(
                "low_threshold",
                self.low_threshold,
                "thresholds must be emergency <= critical <= low < 1",
            )
        if self.initial_remaining > 1.0:
            raise VehicleConfigError("initial_remaining", self.initial_remaining, "must be <= 1")


@dataclass(frozen=True)
class BatteryReading:
    """One vehicle's battery now (what the endpoint sends)."""

    voltage_v: float
    current_a: float
    consumed_mah: float
    energy_j: float
    remaining: float  # 0..1
    charge_state: int  # CHARGE_*
    cells: int
    cell_voltage_v: float
    throttle: float  # thrust / max thrust, 0..1 (VFR_HUD)
    time_remaining_s: float  # at the present current


class BatteryBank:
    """The batteries of n vehicles, advanced together once per guidance period."""

    def __init__(
        self, n: int, params: BatteryParams, hover_thrust_n: float, max_thrust_n: float
    ) -> None:
        if not (math.isfinite(hover_thrust_n) and 0.0 < hover_thrust_n <= max_thrust_n):
            raise VehicleConfigError("hover_thrust_n", hover_thrust_n, "must be in (0, max]")
        self.params = params
        self._hover_n = float(hover_thrust_n)
        self._max_n = float(max_thrust_n)
        self._consumed_mah = np.full(n, (1.0 - params.initial_remaining) * params.capacity_mah)
        self._current_a = np.full(n, params.idle_current_a)
        self._thrust_n = np.zeros(n)
        self._per_hover = 1.0 / self._hover_n
        self._idle_a = params.idle_current_a
        self._hover_a = params.hover_current_a
        # Per-vehicle charge-state thresholds (fractions; `set_thresholds`, PX4 BAT_*_THR).
        self._low = np.full(n, params.low_threshold)
        self._critical = np.full(n, params.critical_threshold)
        self._emergency = np.full(n, params.emergency_threshold)
        self._low_consumed_mah = 0.0
        self._refresh_low_consumed()
        self._state = self._charge_states()
        self._all_ok = bool((self._state == CHARGE_OK).all())

    def _refresh_low_consumed(self) -> None:
        """The fast path's bound: below this consumed charge (mAh) every pack is above its
        own low threshold (the highest threshold of them all sets it)."""
        highest = float(self._low.max()) if self._low.size else 0.0
        self._low_consumed_mah = (1.0 - highest) * self.params.capacity_mah

    def thresholds(self, row: int) -> tuple[float, float, float]:
        """(low, critical, emergency) thresholds (fractions of the capacity) of one vehicle."""
        return float(self._low[row]), float(self._critical[row]), float(self._emergency[row])

    def set_thresholds(self, row: int, low: float, critical: float, emergency: float) -> None:
        """Change one vehicle's thresholds (fractions; PX4 BAT_LOW_THR, BAT_CRIT_THR,
        BAT_EMERGEN_THR), the others' unchanged. Raises VehicleConfigError unless
        0 <= emergency <= critical <= low < 1. A charge state they change is reported by
        the next `update` (its changed rows), as any other change."""
        for name, value in (("low", low), ("critical", critical), ("emergency", emergency)):
            if isinstance(value, bool) or not math.isfinite(value):
                raise VehicleConfigError(f"{name}_threshold", value, "must be a finite number")
        if not 0.0 <= emergency <= critical <= low < 1.0:
            raise VehicleConfigError(
                "thresholds",
                (low, critical, emergency),
                "must be emergency <= critical <= low < 1",
            )
        self._low[row] = low
        self._critical[row] = critical
        self._emergency[row] = emergency
        self._refresh_low_consumed()
        self._all_ok = False  # the next update compares every pack with its thresholds

    def update(self, dt_s: float, thrust_n: NDArray[np.float64]) -> NDArray[np.intp]:
        """Drain over dt_s under each vehicle's thrust (N, held for the period); returns the
        rows whose charge state changed (usually none)."""
        # (thrust is within [0, max] by the dynamics' limits; throttle() divides lazily)
        ratio = thrust_n * self._per_hover
        current = self._idle_a + self._hover_a * ratio * np.sqrt(ratio)
        self._current_a = current
        self._thrust_n = thrust_n
        self._consumed_mah += current * (dt_s / 3.6)
        if self._all_ok and self._consumed_mah.max() < self._low_consumed_mah:
            return _NONE  # every pack above the low threshold (the common case): no change
        state = self._charge_states()
        changed = np.flatnonzero(state != self._state)
        self._state = state
        self._all_ok = bool((state == CHARGE_OK).all())
        return changed

    def _remaining(self) -> NDArray[np.float64]:
        result: NDArray[np.float64] = np.clip(
            1.0 - self._consumed_mah / self.params.capacity_mah, 0.0, 1.0
        )
        return result

    def _charge_states(self) -> NDArray[np.int64]:
        r = self._remaining()
        state = np.full(r.shape, CHARGE_OK, dtype=np.int64)
        state[r < self._low] = CHARGE_LOW
        state[r < self._critical] = CHARGE_CRITICAL
        state[r < self._emergency] = CHARGE_EMERGENCY
        return state

    def charge_state(self, row: int) -> int:
        """CHARGE_* of one vehicle."""
        return int(self._state[row])

    def remaining(self, row: int) -> float:
        """Remaining charge (0..1) of one vehicle."""
        return min(1.0, max(0.0, 1.0 - float(self._consumed_mah[row]) / self.params.capacity_mah))

    def throttle(self, row: int) -> float:
        """Thrust / max thrust (0..1) of one vehicle in the last step."""
        return min(1.0, max(0.0, float(self._thrust_n[row]) / self._max_n))

    def reading(self, row: int) -> BatteryReading:
        """One vehicle's battery now (scalar arithmetic: one row, a few times a second)."""
        p = self.params
        remaining = self.remaining(row)
        current = float(self._current_a[row])
        voltage = max(0.0, p.cells * _ocv(remaining) - current * p.internal_resistance_ohm)
        left_mah = remaining * p.capacity_mah
        # energy delivered: cells x the open-circuit voltage integrated over the charge drawn
        # (the sag's i^2 R loss, a few per cent, left out)
        drawn_as = (p.initial_remaining - remaining) * p.capacity_mah * 3.6
        span = p.initial_remaining - remaining
        mean_ocv = _ocv_mean(remaining, p.initial_remaining) if span > 0.0 else 0.0
        energy_j = p.cells * mean_ocv * drawn_as
        return BatteryReading(
            voltage_v=voltage,
            current_a=current,
            consumed_mah=float(self._consumed_mah[row]),
            energy_j=energy_j,
            remaining=remaining,
            charge_state=int(self._state[row]),
            cells=p.cells,
            cell_voltage_v=voltage / p.cells,
            throttle=self.throttle(row),
            time_remaining_s=left_mah * 3.6 / current if current > 0.0 else 0.0,
        )


class BatteryView:
    """One row of a `BatteryBank`: what a vehicle's endpoint reads."""

    __slots__ = ("_bank", "_row")

    def __init__(self, bank: BatteryBank, row: int) -> None:
        self._bank = bank
        self._row = row

    def reading(self) -> BatteryReading:
        """The pack now."""
        return self._bank.reading(self._row)

    def throttle(self) -> float:
        """Thrust / max thrust (0..1) of the last step."""
        return self._bank.throttle(self._row)

    def thresholds(self) -> tuple[float, float, float]:
        """(low, critical, emergency) charge-state thresholds (fractions) of this pack."""
        return self._bank.thresholds(self._row)

    def set_thresholds(self, low: float, critical: float, emergency: float) -> None:
        """Change this pack's thresholds only (`BatteryBank.set_thresholds`)."""
        self._bank.set_thresholds(self._row, low, critical, emergency)
