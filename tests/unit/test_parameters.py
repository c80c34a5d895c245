"""The parameter table and its validation (`vehicle.parameters`): PX4's names, types and
bounds, enumerations, the cross-parameter orderings, byte-wise INT32 encoding, and the
mapping onto the autopilot's configuration (initial values change nothing)."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from fleet_wire.mavlink import MavlinkCodec, mav
from vehicle.autopilot import Autopilot, AutopilotConfig
from vehicle.errors import VehicleConfigError
from vehicle.guidance import MotionLimits
from vehicle.parameters import (
    GROUP_AUTOPILOT,
    GROUP_BATTERY,
    GROUP_ENDPOINT,
    GROUP_IDENTITY,
    PARAM_TYPE_INT32,
    PARAM_TYPE_REAL32,
    PARAMETERS,
    SPECS,
    ParameterStore,
    airframe_ceilings,
    autopilot_config,
    autopilot_values,
    battery_values,
    int32_from_wire,
    int32_to_wire,
    mission_limits,
    offered,
)
from vehicle.setpoint import KinematicState

pytestmark = pytest.mark.unit

PX4_NAMES = frozenset(
    {
        # read from PX4-Autopilot's parameter definitions (commander_params.yaml,
        # mc_pos_control's *_params.yaml, navigator's mission and battery parameters,
        # mavlink's MAV_SYS_ID / MAV_TYPE)
        "MIS_TAKEOFF_ALT",
        "MAV_SYS_ID",
        "MAV_TYPE",
        "MPC_XY_VEL_MAX",
        "MPC_Z_VEL_MAX_UP",
        "MPC_ACC_HOR",
        "COM_DL_LOSS_T",
        "NAV_DLL_ACT",
        "MPC_LAND_SPEED",
        "NAV_ACC_RAD",
        "COM_DISARM_PRFLT",
        "COM_LOW_BAT_ACT",
        "BAT_LOW_THR",
        "BAT_CRIT_THR",
        "BAT_EMERGEN_THR",
    }
)

AIRFRAME = MotionLimits()  # 5 m/s, 2 m/s, 3 m/s^2


def full_store(config: AutopilotConfig | None = None) -> ParameterStore:
    cfg = config if config is not None else AutopilotConfig()
    values = {"MAV_SYS_ID": 1.0, "MAV_TYPE": 2.0}
    values.update(autopilot_values(cfg))
    values.update(battery_values((0.15, 0.07, 0.05)))
    bounds = airframe_ceilings(AIRFRAME)
    bounds["MIS_TAKEOFF_ALT"] = (cfg.min_altitude_m, cfg.max_altitude_m)
    return ParameterStore(PARAMETERS, values, bounds)


def test_every_name_is_a_px4_name_or_the_projects_own_and_fits_param_id() -> None:
    names = [spec.name for spec in PARAMETERS]
    assert len(set(names)) == len(names)
    for spec in PARAMETERS:
        assert 1 <= len(spec.name) <= 16 and spec.name.isascii(), spec.name
        assert spec.name in PX4_NAMES or spec.name.startswith("CDF_"), spec.name
        assert spec.param_type in (PARAM_TYPE_INT32, PARAM_TYPE_REAL32)
        assert spec.description and spec.px4_meaning
        assert spec.group in (GROUP_ENDPOINT, GROUP_AUTOPILOT, GROUP_BATTERY, GROUP_IDENTITY)
    assert (PARAM_TYPE_INT32, PARAM_TYPE_REAL32) == (
        mav.MAV_PARAM_TYPE_INT32,
        mav.MAV_PARAM_TYPE_REAL32,
    )
    # PX4's types
    ints = {s.name for s in PARAMETERS if s.param_type == PARAM_TYPE_INT32}
    assert ints == {"MAV_SYS_ID", "MAV_TYPE", "COM_DL_LOSS_T", "NAV_DLL_ACT", "COM_LOW_BAT_ACT"}
    assert (SPECS["COM_DL_LOSS_T"].min_value, SPECS["COM_DL_LOSS_T"].max_value) == (5.0, 300.0)
    assert offered(frozenset({GROUP_IDENTITY})) == (SPECS["MAV_SYS_ID"], SPECS["MAV_TYPE"])


def test_signaling_nan_patterns_are_the_only_int32_a_python_float_loses() -> None:
    assert signaling_nan_bits(0x7F800001) and signaling_nan_bits(-0x7FFFFF)
    assert int32_from_wire(int32_to_wire(0x7F800001)) != 0x7F800001
    for value in (0, 1, -1, 300, 2**24, -(2**31), 2**31 - 1, 0x7FC00001):
        assert not signaling_nan_bits(value)
        assert int32_from_wire(int32_to_wire(value)) == value


def test_a_spec_refuses_a_name_longer_than_param_id() -> None:
    with pytest.raises(VehicleConfigError, match="16"):
        dataclasses.replace(SPECS["NAV_ACC_RAD"], name="NAV_ACC_RAD_TOO_LONG")


def test_initial_values_give_back_the_configuration() -> None:
    """Nothing changes until a set: the parameters of a configuration map back onto it."""
    for cfg in (
        AutopilotConfig(),
        AutopilotConfig(gcs_link_timeout_s=None, preflight_disarm_timeout_s=None),
        AutopilotConfig(gcs_link_timeout_s=2.5, critical_battery_lands=False),
    ):
        assert autopilot_config(cfg, autopilot_values(cfg)) == cfg
    values = autopilot_values(AutopilotConfig(gcs_link_timeout_s=None))
    assert (values["NAV_DLL_ACT"], values["COM_DL_LOSS_T"]) == (0.0, 10.0)  # PX4's default


def test_bounds_and_whole_numbers() -> None:
    store = full_store()
    assert store.check("COM_DL_LOSS_T", 5.0) is None
    assert store.check("COM_DL_LOSS_T", 300.0) is None
    assert store.check("COM_DL_LOSS_T", 4.0) == "COM_DL_LOSS_T 4 refused: must be within [5, 300] s"
    assert store.check("COM_DL_LOSS_T", 301.0) is not None
    assert (
        store.check("COM_DL_LOSS_T", 10.5) == "COM_DL_LOSS_T 10.5 refused: must be a whole number"
    )
    for bad in (math.nan, math.inf, -math.inf):
        reason = store.check("NAV_ACC_RAD", bad)
        assert reason is not None and reason.startswith("NAV_ACC_RAD ") and "finite" in reason
    # the airframe's limits are the ceiling of the MPC_* limits
    assert store.check("MPC_XY_VEL_MAX", 5.0) is None
    assert store.check("MPC_XY_VEL_MAX", 5.5) == (
        "MPC_XY_VEL_MAX 5.5 refused: must be within [0.1, 5] m/s"
    )
    assert store.check("MPC_ACC_HOR", 3.5) is not None
    # the take-off altitude within the autopilot's altitude range
    assert store.check("MIS_TAKEOFF_ALT", 0.5) is not None
    assert store.check("MIS_TAKEOFF_ALT", 120.0) is None
    # COM_DISARM_PRFLT: negative disables, as PX4
    assert store.check("COM_DISARM_PRFLT", -1.0) is None
    cfg = autopilot_config(AutopilotConfig(), {**store.values(), "COM_DISARM_PRFLT": -1.0})
    assert cfg.preflight_disarm_timeout_s is None


def test_enumerations_accept_only_what_the_vehicle_implements() -> None:
    store = full_store()
    assert store.check("COM_LOW_BAT_ACT", 0.0) is None
    assert store.check("COM_LOW_BAT_ACT", 2.0) is None
    for value in (1.0, 3.0):
        assert store.check("COM_LOW_BAT_ACT", value) == (
            f"COM_LOW_BAT_ACT {value:g} refused: return mode is not implemented"
        )
    assert store.check("COM_LOW_BAT_ACT", 7.0) == (
        "COM_LOW_BAT_ACT 7 refused: must be one of 0 warning, 2 land"
    )
    assert store.check("NAV_DLL_ACT", 1.0) is None
    reason = store.check("NAV_DLL_ACT", 2.0)
    assert reason is not None and "return mode is not implemented" in reason
    values = {**store.values(), "COM_LOW_BAT_ACT": 0.0, "NAV_DLL_ACT": 0.0}
    cfg = autopilot_config(AutopilotConfig(), values)
    assert not cfg.critical_battery_lands and cfg.gcs_link_timeout_s is None


def test_battery_thresholds_stay_ordered() -> None:
    store = full_store()
    assert store.set("BAT_CRIT_THR", 0.2) == (
        "BAT_CRIT_THR 0.2 refused: must not exceed BAT_LOW_THR 0.15"
    )
    assert store.set("BAT_EMERGEN_THR", 0.08) == (
        "BAT_EMERGEN_THR 0.08 refused: must not exceed BAT_CRIT_THR 0.07"
    )
    assert store.set("BAT_LOW_THR", 0.06) is not None  # below the spec's 0.12 and the critical
    assert store.value("BAT_CRIT_THR") == 0.07  # refused sets change nothing
    assert store.set("BAT_LOW_THR", 0.3) is None
    assert store.set("BAT_CRIT_THR", 0.2) is None  # in order now
    assert store.set("BAT_LOW_THR", 0.15) == (
        "BAT_LOW_THR 0.15 refused: must not be below BAT_CRIT_THR 0.2"
    )
    # the landing rate within the vertical speed limit
    assert store.check("MPC_LAND_SPEED", 1.9) is None
    assert store.check("MPC_LAND_SPEED", 2.5) is not None


def test_read_only_parameters_say_why() -> None:
    reason = full_store().check("MAV_SYS_ID", 7.0)
    assert reason is not None and reason.startswith("MAV_SYS_ID 7 refused")
    assert "reboot" in reason


def test_mission_limits_never_exceed_the_airframe() -> None:
    values = full_store().values()
    assert mission_limits(values, AIRFRAME) == AIRFRAME
    slow = MotionLimits(max_speed_mps=1.0)
    assert mission_limits(values, slow).max_speed_mps == 1.0
    values["MPC_XY_VEL_MAX"] = 2.0
    assert mission_limits(values, AIRFRAME).max_speed_mps == 2.0


def signaling_nan_bits(value: int) -> bool:
    """The int32's bits are a float32 signaling NaN (exponent all ones, quiet bit clear,
    mantissa not zero), which a Python float (a double) cannot carry: it comes back quiet.
    Those are integers beyond 2 139 095 040 in magnitude: no parameter's value."""
    bits = value & 0xFFFFFFFF
    return (bits & 0x7F800000) == 0x7F800000 and not bits & 0x00400000 and bool(bits & 0x3FFFFF)


@given(st.integers(min_value=-(2**31), max_value=2**31 - 1))
def test_int32_byte_wise_round_trip(value: int) -> None:
    assume(not signaling_nan_bits(value))
    wire = int32_to_wire(value)
    assert int32_from_wire(wire) == value
    # and through a PARAM_VALUE frame, as a ground station receives it
    vehicle, gcs = MavlinkCodec(1, 1), MavlinkCodec(245, 190)
    message = mav.MAVLink_param_value_message(b"COM_DL_LOSS_T", wire, PARAM_TYPE_INT32, 1, 0)
    (decoded,) = gcs.decode(vehicle.encode(message))
    assert int32_from_wire(float(decoded.param_value)) == value


@given(st.floats(width=32, allow_nan=False))
def test_real32_values_travel_exactly(value: float) -> None:
    vehicle, gcs = MavlinkCodec(1, 1), MavlinkCodec(245, 190)
    message = mav.MAVLink_param_value_message(b"NAV_ACC_RAD", value, PARAM_TYPE_REAL32, 1, 0)
    (decoded,) = gcs.decode(vehicle.encode(message))
    assert float(decoded.param_value) == value


def test_reconfigure_keeps_moves_in_flight_and_plans_new_ones_with_new_limits() -> None:
    free = AutopilotConfig(require_mission_to_arm=False)
    ap = Autopilot(1, 10.0, free)
    ground = KinematicState(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, True)
    assert ap.arm(0.0, ground).accepted and ap.takeoff(0.0, ground, 10.0).accepted
    climb = ap._takeoff
    assert climb is not None
    end_s = climb.end_t_s
    slow = dataclasses.replace(ap.config, max_climb_mps=0.5, touchdown_speed_mps=0.2)
    ap.reconfigure(slow, 1.0)
    assert ap._takeoff is climb and climb.end_t_s == end_s  # the climb keeps its profile
    assert ap.config.max_climb_mps == 0.5 and ap._limits.max_climb_mps == 0.5
    air = KinematicState(1.0, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0), 0.0, 0.0, 0.0, False)
    assert ap.land(1.0, air).accepted
    landing = ap._landing
    assert landing is not None
    # a 10 m descent at 0.5 m/s at most: at least 1.875 * 10 / 0.5 = 37.5 s (2 m/s: 9.4 s)
    assert landing.descent_end_t_s - 1.0 >= 37.5 - 1e-9
    assert landing.touchdown_speed_mps == 0.2
    timeouts = dataclasses.replace(ap.config, leader_timeout_s=3.0, gcs_link_timeout_s=None)
    ap.reconfigure(timeouts, 2.0)
    assert (ap._leader_timeout_s, ap._link_timeout_s) == (3.0, None)
