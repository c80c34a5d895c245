"""Scenario model: everything the planner and the simulation need to know about one mission.

A scenario is a TOML file (see sim/scenarios/case1.toml). `load_scenario` parses it, validates
every field and every cross-field premise of the method, and returns a frozen `Scenario`;
any problem raises `ScenarioError` listing every bad field by name with its value.

Frame: the paper's ground frame, x east, y north, z up, metres. Leader positions lie on the
planner's grid: x = x_min_m + i * dp_m, y = y_min_m + j * dp_m.

"paper notes N" cites entry N of docs/paper_notes.md, the project's notes on the paper.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from ground_station.deformation import (
    alpha_weights,
    deformation_eigenvalues,
    jacobian_and_displacement,
    safety_bounds,
)
from ground_station.errors import FieldProblem, ScenarioError
from ground_station.geometry import hull_zones_clearance_m
from ground_station.presence import PresenceBump, PresenceField

FloatArray = npt.NDArray[np.float64]
XY = tuple[float, float]
CostModel = Literal["exposure", "paper"]


@dataclass(frozen=True)
class Bounds:
    """Rectangular motion space MO of the leaders' desired positions (m)."""

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float


@dataclass(frozen=True)
class Airframe:
    """Limits of one quadcopter airframe (all UAVs are the same, paper assumption 3).

    mass_kg: take-off mass; max_thrust_n: total thrust available; max_tilt_rad: largest roll
    or pitch the controller may ask for; max_speed_mps / max_accel_mps2: horizontal limits the
    time law must respect; max_climb_mps: vertical speed limit for take-off and landing.
    """

    mass_kg: float
    max_thrust_n: float
    max_tilt_rad: float
    max_speed_mps: float
    max_accel_mps2: float
    max_climb_mps: float


@dataclass(frozen=True)
class PlannerLimits:
    """Bounds on the A* search and trajectory options.

    max_expansions: node limit, the primary and deterministic one (the same file stops at the
    same expansion with the same partial result on any machine, loaded or not);
    time_limit_s: CPU-time limit of one search, in CPU seconds of the planning thread
    (time.thread_time, not wall time, so a loaded machine does not hit it sooner; the key
    keeps its historical name); max_memory_mb: limit on the estimated storage of the open
    list and node table (astar.search_memory_bytes, entries times bytes per entry, 1 MB =
    2**20 bytes; default 2048), so a search stops with exit 3 instead of exhausting memory;
    merge_collinear: merge consecutive steps with the same 6-D direction into one segment;
    mode: "exact" (A*: the optimal plan or a refusal) or "anytime" (a valid plan within
    anytime_budget_s CPU seconds with a proven bound cost / lower bound, planner.anytime).
    """

    max_expansions: int = 2_000_000
    time_limit_s: float = 60.0
    merge_collinear: bool = True
    max_memory_mb: float = 2048.0  # after merge_collinear: positional PlannerLimits(n, t, merge)
    mode: str = "exact"
    anytime_budget_s: float = 1.0


@dataclass(frozen=True)
class Home:
    """Geodetic origin of the local frame, for MAVLink's global frames (WGS-84)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class Scenario:
    """A validated mission: formation, safety radii, grid, cost model, world and airframe."""

    name: str
    leaders_initial_xy_m: tuple[XY, XY, XY]
    leaders_target_xy_m: tuple[XY, XY, XY]
    followers_initial_xy_m: tuple[XY, ...]
    z_m: float
    epsilon_m: float
    delta_m: float
    dp_m: float
    dt_s: float
    zeta_s: float
    zeta_h: float
    cost_model: CostModel
    bounds: Bounds
    no_fly_zones: tuple[tuple[XY, ...], ...]
    presence: PresenceField
    airframe: Airframe
    home: Home
    planner: PlannerLimits = field(default_factory=PlannerLimits)
    description: str = ""
    no_fly_zone_names: tuple[str, ...] = ()
    """The zones' names in file order ("" for an unnamed zone; may be empty)."""

    # ---- array views used by the numerical cores -------------------------------------------

    @property
    def leaders_initial(self) -> FloatArray:
        """(3, 2) initial leader positions (m)."""
        return np.asarray(self.leaders_initial_xy_m, dtype=np.float64)

    @property
    def leaders_target(self) -> FloatArray:
        """(3, 2) target leader positions (m)."""
        return np.asarray(self.leaders_target_xy_m, dtype=np.float64)

    @property
    def followers_initial(self) -> FloatArray:
        """(n_f, 2) initial follower positions (m)."""
        return np.asarray(self.followers_initial_xy_m, dtype=np.float64).reshape(-1, 2)

    @property
    def everyone_initial(self) -> FloatArray:
        """(N, 2) initial positions, leaders 1-3 first, then followers in file order."""
        return np.vstack([self.leaders_initial, self.followers_initial])

    @property
    def zones(self) -> tuple[FloatArray, ...]:
        """No-fly zones as (m, 2) counter-clockwise vertex arrays (m)."""
        return tuple(np.asarray(z, dtype=np.float64) for z in self.no_fly_zones)

    @property
    def n_uavs(self) -> int:
        return 3 + len(self.followers_initial_xy_m)


# ============================================================================================
# Loading and validation
# ============================================================================================
#
# A scenario file has one table per concern (see sim/scenarios/case1.toml):
#
#   name, description                   top-level strings
#   [formation]   leaders_initial_xy_m, leaders_target_xy_m, z_m, and either
#                 followers_initial_xy_m or followers_lattice = n (`follower_lattice`)
#   [safety]      epsilon_m, delta_m
#   [grid]        dp_m, x_min_m, x_max_m, y_min_m, y_max_m
#   [timing]      dt_s
#   [cost]        model (optional, default "exposure"), zeta_s, zeta_h
#   [[no_fly_zones]]    name, vertices_xy_m                        (optional, any number)
#   [presence]    [[presence.bumps]] name, peak, centre_xy_m, sigma_m, cutoff_sigmas,
#                 velocity_xy_mps, t_start_s, t_end_s               (optional, any number)
#   [airframe]    mass_kg, max_thrust_n, max_tilt_deg, max_speed_mps, max_accel_mps2,
#                 max_climb_mps
#   [home]        lat_deg, lon_deg, alt_m
#   [planner]     max_expansions (node limit), time_limit_s (CPU seconds, not wall time),
#                 max_memory_mb (search storage, default 2048), merge_collinear,
#                 mode ("exact" or "anytime"), anytime_budget_s (CPU s)  (optional, defaults)
#
# Validation has two stages. The structural stage (pydantic, unknown keys forbidden, a string
# is never a number, ints are accepted for floats, no inf/nan) runs on the whole file and then,
# if the file is bad, once more table by table so that the semantic stage can still check the
# tables that are well formed. The semantic stage checks the premises of the method (paper notes
# 4, 5 and 6). Every problem is collected; one ScenarioError lists them all.

GRAVITY_MPS2 = 9.80665
GRID_TOLERANCE_M = 1e-6  # a leader position must be this close to a grid node
BARYCENTRIC_TOLERANCE = 1e-9  # a follower's smallest alpha-weight must exceed this
AREA_TOLERANCE_M2 = 1e-6  # |signed area| at or below this is a degenerate triangle
# Quintic minimum-jerk step 10 s^3 - 15 s^4 + 6 s^5 over a length L in time dt (paper notes 6):
MIN_JERK_PEAK_SPEED = 1.875  # peak speed = 1.875 L / dt (at s = 1/2)
MIN_JERK_PEAK_ACCEL = 10.0 / math.sqrt(3.0)  # peak |acceleration| = 5.7735 L / dt^2

# ---- structural models ------------------------------------------------------------------------

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Positive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0.0)]
NonNegative = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0.0)]
Peak = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0.0, le=1.0)]
Tilt = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0.0, lt=90.0)]
Latitude = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-90.0, le=90.0)]
Longitude = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-180.0, le=180.0)]
Text = Annotated[str, Field(strict=True)]
Name = Annotated[str, Field(strict=True, min_length=1)]
Pair = tuple[Finite, Finite]
Triangle = Annotated[list[Pair], Field(min_length=3, max_length=3)]


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


_T = TypeVar("_T", bound=_Table)


LATTICE_MAX = 100
"""Largest `followers_lattice` denominator (4,851 followers)."""


class _Formation(_Table):
    leaders_initial_xy_m: Triangle
    leaders_target_xy_m: Triangle
    followers_initial_xy_m: list[Pair] | None = None
    followers_lattice: Annotated[int, Field(strict=True, ge=3, le=LATTICE_MAX)] | None = None
    z_m: Positive

    def followers_xy_m(self) -> list[Pair]:
        """The followers' initial positions (m): the given list, or the lattice's points
        (none when neither or both are given: the semantic check reports that)."""
        if (self.followers_initial_xy_m is None) == (self.followers_lattice is None):
            return []
        if self.followers_initial_xy_m is not None:
            return self.followers_initial_xy_m
        assert self.followers_lattice is not None
        tri0 = np.asarray(self.leaders_initial_xy_m, dtype=np.float64)
        return [(float(x), float(y)) for x, y in follower_lattice(tri0, self.followers_lattice)]


def follower_lattice(tri0_xy_m: FloatArray, n: int) -> FloatArray:
    """The interior points of the barycentric lattice of denominator `n` of a triangle.

    Every alpha = (i, j, k) / n with i, j, k >= 1 and i + j + k = n, in the order i
    descending, then j descending; position = sum_l alpha_l P_l (m), rounded to 4 decimals
    (a tenth of a millimetre, below every tolerance of the method). (n - 1)(n - 2) / 2 points,
    each strictly inside (smallest alpha-weight 1/n) and evenly spread: the follower
    placement of case 1 (n = 7, 15 followers). Whether Theorem 1's bounds still hold for the
    spacing is the semantic check's to say (denser lattices need smaller epsilon, delta).
    """
    if n < 3:
        raise ValueError(f"lattice denominator must be >= 3, got {n}")
    rows = [
        (i / n, j / n, (n - i - j) / n)
        for i in range(n - 2, 0, -1)
        for j in range(n - i - 1, 0, -1)
    ]
    alphas = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    return np.round(alphas @ np.asarray(tri0_xy_m, dtype=np.float64), 4) + 0.0


class _Safety(_Table):
    epsilon_m: Positive
    delta_m: Positive


class _Grid(_Table):
    dp_m: Positive
    x_min_m: Finite
    x_max_m: Finite
    y_min_m: Finite
    y_max_m: Finite


class _Timing(_Table):
    dt_s: Positive


class _Cost(_Table):
    model: CostModel = "exposure"  # the default README and the case files document
    zeta_s: Positive
    zeta_h: NonNegative


class _Zone(_Table):
    name: Text = ""
    vertices_xy_m: list[Pair]


class _Bump(_Table):
    name: Text = ""
    peak: Peak
    centre_xy_m: Pair
    sigma_m: Positive
    cutoff_sigmas: Positive = 3.0
    velocity_xy_mps: Pair = (0.0, 0.0)
    t_start_s: Finite = 0.0
    t_end_s: Finite = 0.0


class _Presence(_Table):
    bumps: list[_Bump] = Field(default_factory=list)


class _Airframe(_Table):
    mass_kg: Positive
    max_thrust_n: Positive
    max_tilt_deg: Tilt
    max_speed_mps: Positive
    max_accel_mps2: Positive
    max_climb_mps: Positive


class _Home(_Table):
    lat_deg: Latitude
    lon_deg: Longitude
    alt_m: Finite


class _Planner(_Table):
    max_expansions: Annotated[int, Field(strict=True, ge=1)] = PlannerLimits.max_expansions
    time_limit_s: Positive = PlannerLimits.time_limit_s  # CPU seconds (time.thread_time)
    max_memory_mb: Positive = PlannerLimits.max_memory_mb
    merge_collinear: Annotated[bool, Field(strict=True)] = PlannerLimits.merge_collinear
    mode: Literal["exact", "anytime"] = "exact"
    anytime_budget_s: Positive = PlannerLimits.anytime_budget_s  # CPU seconds


class _File(_Table):
    name: Name
    description: Text = ""
    formation: _Formation
    safety: _Safety
    grid: _Grid
    timing: _Timing
    cost: _Cost
    no_fly_zones: list[_Zone] = Field(default_factory=list)
    presence: _Presence = Field(default_factory=_Presence)
    airframe: _Airframe
    home: _Home
    planner: _Planner = Field(default_factory=_Planner)


_TABLES: dict[str, type[_Table]] = {
    "formation": _Formation,
    "safety": _Safety,
    "grid": _Grid,
    "timing": _Timing,
    "cost": _Cost,
    "presence": _Presence,
    "airframe": _Airframe,
    "home": _Home,
    "planner": _Planner,
}


def _dotted(loc: Sequence[int | str]) -> str:
    """('formation', 'followers_initial_xy_m', 3) -> 'formation.followers_initial_xy_m[3]'."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else part
    return out or "scenario"


def _structural_problems(
    err: ValidationError, prefix: tuple[int | str, ...] = ()
) -> list[FieldProblem]:
    problems: list[FieldProblem] = []
    for e in err.errors():
        loc = prefix + tuple(e["loc"])
        kind = e["type"]
        if kind == "missing" and loc and isinstance(loc[-1], int):
            # a too-short [x, y] pair: pydantic reports the missing element, name the pair
            problems.append(FieldProblem(_dotted(loc[:-1]), e["input"], "expected an [x, y] pair"))
        elif kind == "missing":
            problems.append(FieldProblem(_dotted(loc), None, "required key missing"))
        elif kind == "extra_forbidden":
            problems.append(FieldProblem(_dotted(loc), e["input"], "unknown key"))
        else:
            reason = e["msg"]
            problems.append(FieldProblem(_dotted(loc), e["input"], reason[:1].lower() + reason[1:]))
    return problems


def _try_table(model: type[_Table], value: object) -> _Table | None:
    try:
        return model.model_validate(value)
    except ValidationError:
        return None


# ---- semantic checks --------------------------------------------------------------------------


def _as_list(points: FloatArray | Sequence[Sequence[float]]) -> list[list[float]]:
    return [[float(v) for v in p] for p in points]


def _signed_area_m2(tri: FloatArray) -> float:
    e1 = tri[1] - tri[0]
    e2 = tri[2] - tri[0]
    return 0.5 * float(e1[0] * e2[1] - e1[1] * e2[0])


def _check_zone(index: int, zone: _Zone, problems: list[FieldProblem]) -> tuple[XY, ...] | None:
    """A simple convex polygon with >= 3 vertices, returned counter-clockwise, or None."""
    field_name = f"no_fly_zones[{index}].vertices_xy_m"
    raw = [(float(x), float(y)) for x, y in zone.vertices_xy_m]
    if len(raw) >= 2 and raw[0] == raw[-1]:
        raw = raw[:-1]  # an explicitly closed ring
    value = _as_list(zone.vertices_xy_m)
    if len(raw) < 3:
        problems.append(FieldProblem(field_name, value, "a zone needs at least 3 vertices"))
        return None
    if len(set(raw)) != len(raw):
        problems.append(FieldProblem(field_name, value, "repeated vertex"))
        return None
    poly = Polygon(raw)
    if not poly.is_valid or not poly.exterior.is_simple:
        problems.append(FieldProblem(field_name, value, "not a simple polygon (edges cross)"))
        return None
    if poly.area <= AREA_TOLERANCE_M2:
        problems.append(FieldProblem(field_name, value, "degenerate polygon (zero area)"))
        return None
    ccw = np.asarray(orient(poly, sign=1.0).exterior.coords, dtype=np.float64)[:-1]
    edges = np.roll(ccw, -1, axis=0) - ccw
    nxt = np.roll(edges, -1, axis=0)
    cross = edges[:, 0] * nxt[:, 1] - edges[:, 1] * nxt[:, 0]
    scale = np.linalg.norm(edges, axis=1) * np.linalg.norm(nxt, axis=1)
    if np.any(cross < -1e-9 * scale):
        problems.append(FieldProblem(field_name, value, "not convex"))
        return None
    return tuple((float(x), float(y)) for x, y in ccw)


def _check_grid(grid: _Grid, problems: list[FieldProblem]) -> bool:
    ok = True
    for lo, hi in (("x_min_m", "x_max_m"), ("y_min_m", "y_max_m")):
        lo_v, hi_v = float(getattr(grid, lo)), float(getattr(grid, hi))
        if not lo_v < hi_v:
            problems.append(
                FieldProblem(f"grid.{hi}", hi_v, f"must be greater than grid.{lo} = {lo_v:g}")
            )
            ok = False
    return ok


def _check_airframe(af: _Airframe, problems: list[FieldProblem]) -> None:
    weight_n = af.mass_kg * GRAVITY_MPS2
    if af.max_thrust_n <= weight_n:
        problems.append(
            FieldProblem(
                "airframe.max_thrust_n",
                af.max_thrust_n,
                f"cannot hover: weight is {weight_n:.4g} N",
            )
        )
        return
    needed_n = af.mass_kg * math.hypot(GRAVITY_MPS2, af.max_accel_mps2)
    needed_tilt = math.degrees(math.atan2(af.max_accel_mps2, GRAVITY_MPS2))
    if needed_n > af.max_thrust_n or needed_tilt > af.max_tilt_deg:
        problems.append(
            FieldProblem(
                "airframe.max_accel_mps2",
                af.max_accel_mps2,
                f"level flight at this acceleration needs {needed_n:.4g} N and "
                f"{needed_tilt:.3g} deg of tilt (max_thrust_n = {af.max_thrust_n:g}, "
                f"max_tilt_deg = {af.max_tilt_deg:g})",
            )
        )


def _check_bump(index: int, bump: _Bump, problems: list[FieldProblem]) -> None:
    if bump.t_end_s < bump.t_start_s:
        problems.append(
            FieldProblem(
                f"presence.bumps[{index}].t_end_s",
                bump.t_end_s,
                f"must not precede t_start_s = {bump.t_start_s:g}",
            )
        )


def _check_leaders_on_grid(
    key: str, tri: FloatArray, grid: _Grid, problems: list[FieldProblem]
) -> None:
    for i, (x, y) in enumerate(tri):
        name = f"formation.{key}[{i}]"
        value = [float(x), float(y)]
        if not (
            grid.x_min_m - GRID_TOLERANCE_M <= x <= grid.x_max_m + GRID_TOLERANCE_M
            and grid.y_min_m - GRID_TOLERANCE_M <= y <= grid.y_max_m + GRID_TOLERANCE_M
        ):
            problems.append(
                FieldProblem(
                    name,
                    value,
                    f"outside the bounds x {grid.x_min_m:g}..{grid.x_max_m:g}, "
                    f"y {grid.y_min_m:g}..{grid.y_max_m:g}",
                )
            )
            continue
        off = [
            abs(v - (lo + round((v - lo) / grid.dp_m) * grid.dp_m))
            for v, lo in ((x, grid.x_min_m), (y, grid.y_min_m))
        ]
        if max(off) > GRID_TOLERANCE_M:
            problems.append(
                FieldProblem(
                    name,
                    value,
                    f"not on the grid (x = {grid.x_min_m:g} + i * {grid.dp_m:g}, "
                    f"y = {grid.y_min_m:g} + j * {grid.dp_m:g})",
                )
            )


def _check_zone_clearance(
    key: str,
    what: str,
    tri: FloatArray,
    zones: list[tuple[int, str, FloatArray]],
    margin_m: float,
    problems: list[FieldProblem],
) -> None:
    for zi, zname, zone in zones:
        label = f"no-fly zone {zname!r} (no_fly_zones[{zi}])" if zname else f"no_fly_zones[{zi}]"
        vertex_bad = False
        for i, p in enumerate(tri):
            c = hull_zones_clearance_m(p[None, :], (zone,))
            if c <= 0.0 or c < margin_m:
                vertex_bad = True
                reason = (
                    f"inside {label}"
                    if c <= 0.0
                    else f"{c:.4g} m from {label}, needs epsilon_m + delta_m = {margin_m:.4g} m"
                )
                problems.append(
                    FieldProblem(f"formation.{key}[{i}]", [float(p[0]), float(p[1])], reason)
                )
        if vertex_bad:
            continue
        c = hull_zones_clearance_m(tri, (zone,))
        if c <= 0.0 or c < margin_m:
            problems.append(
                FieldProblem(
                    f"formation.{key}",
                    _as_list(tri),
                    f"the {what} triangle is {c:.4g} m from {label}, "
                    f"needs epsilon_m + delta_m = {margin_m:.4g} m",
                )
            )


def _check_followers_inside(
    tri0: FloatArray, followers: FloatArray, problems: list[FieldProblem]
) -> bool:
    if followers.shape[0] == 0:
        return True
    alphas = alpha_weights(tri0, followers)
    ok = True
    for k, (a, p) in enumerate(zip(alphas, followers, strict=True)):
        smallest = float(a.min())
        if smallest > BARYCENTRIC_TOLERANCE:
            continue
        ok = False
        where = "outside" if smallest < -BARYCENTRIC_TOLERANCE else "on an edge of"
        problems.append(
            FieldProblem(
                f"formation.followers_initial_xy_m[{k}]",
                [float(p[0]), float(p[1])],
                f"{where} the initial leading triangle (alpha-weights "
                f"{[round(float(v), 6) + 0.0 for v in a]}); followers must be strictly inside",
            )
        )
    return ok


def _check_theorem1(
    tri0: FloatArray,
    target: FloatArray | None,
    followers: FloatArray,
    safety: _Safety,
    problems: list[FieldProblem],
) -> None:
    eps, delta = safety.epsilon_m, safety.delta_m
    sb = safety_bounds(tri0, followers, eps, delta)
    if not sb.delta_max_m > 0.0:
        from_ds = 0.5 * (sb.d_s_m - 2.0 * eps)
        from_db = sb.d_b_m - eps
        everyone = np.vstack([tri0, followers])
        if from_ds <= from_db:
            dist = np.linalg.norm(everyone[:, None, :] - everyone[None, :, :], axis=-1)
            dist[np.diag_indices_from(dist)] = np.inf
            flat = int(np.argmin(dist))
            i, j = sorted(divmod(flat, dist.shape[1]))
            field_name = (
                "formation.leaders_initial_xy_m" if j < 3 else "formation.followers_initial_xy_m"
            )
            problems.append(
                FieldProblem(
                    field_name,
                    round(sb.d_s_m, 6),
                    f"d_s = {sb.d_s_m:.6g} m (smallest distance between two UAVs, UAV {i + 1} "
                    f"at {everyone[i].tolist()} and UAV {j + 1} at {everyone[j].tolist()}) gives "
                    f"delta_max = (d_s - 2 epsilon_m)/2 = {from_ds:.4g} m <= 0 with "
                    f"epsilon_m = {eps:g} (Theorem 1)",
                )
            )
        else:
            problems.append(
                FieldProblem(
                    "formation.followers_initial_xy_m",
                    round(sb.d_b_m, 6),
                    f"d_b = {sb.d_b_m:.6g} m (smallest distance of a follower from a side of "
                    f"the initial triangle) gives delta_max = d_b - epsilon_m = {from_db:.4g} m "
                    f"<= 0 with epsilon_m = {eps:g} (Theorem 1)",
                )
            )
        return
    if sb.lambda_min >= 1.0:
        problems.append(
            FieldProblem(
                "safety.delta_m",
                delta,
                f"must be below delta_max = {sb.delta_max_m:.4g} m (d_s = {sb.d_s_m:.4g} m, "
                f"d_b = {sb.d_b_m:.4g} m); lambda_min = {sb.lambda_min:.4g} >= 1 leaves no "
                "room to deform",
            )
        )
        return
    if target is None:
        return
    q, _ = jacobian_and_displacement(target, tri0)
    lam1 = float(deformation_eigenvalues(q)[0])
    if lam1 < sb.lambda_min:
        problems.append(
            FieldProblem(
                "formation.leaders_target_xy_m",
                _as_list(target),
                f"the target needs lambda_1 = {lam1:.4f} < lambda_min = {sb.lambda_min:.4f} "
                "(Theorem 1: it deforms the formation too much)",
            )
        )


def _check_dt(timing: _Timing, grid: _Grid, af: _Airframe, problems: list[FieldProblem]) -> None:
    step_m = math.sqrt(2.0) * grid.dp_m  # one diagonal grid step
    dt = timing.dt_s
    speed = MIN_JERK_PEAK_SPEED * step_m / dt
    accel = MIN_JERK_PEAK_ACCEL * step_m / dt**2
    dt_min = max(
        MIN_JERK_PEAK_SPEED * step_m / af.max_speed_mps,
        math.sqrt(MIN_JERK_PEAK_ACCEL * step_m / af.max_accel_mps2),
    )
    if speed > af.max_speed_mps or accel > af.max_accel_mps2:
        problems.append(
            FieldProblem(
                "timing.dt_s",
                dt,
                f"too short for the airframe: a diagonal grid step ({step_m:.4g} m) peaks at "
                f"{speed:.4g} m/s and {accel:.4g} m/s^2 (limits {af.max_speed_mps:g} m/s, "
                f"{af.max_accel_mps2:g} m/s^2); needs dt_s >= {dt_min:.4g} s",
            )
        )


def _semantic_problems(
    formation: _Formation | None,
    safety: _Safety | None,
    grid: _Grid | None,
    timing: _Timing | None,
    zones: Sequence[tuple[int, _Zone]],
    bumps: Sequence[tuple[int, _Bump]],
    airframe: _Airframe | None,
) -> tuple[list[FieldProblem], tuple[tuple[XY, ...], ...]]:
    """Every cross-field problem of the well-formed tables, and the normalised zones."""
    problems: list[FieldProblem] = []
    grid_ok = grid is not None and _check_grid(grid, problems)
    if airframe is not None:
        _check_airframe(airframe, problems)
    for bi, bump in bumps:
        _check_bump(bi, bump, problems)
    good_zones: list[tuple[int, str, FloatArray]] = []
    normalised: list[tuple[XY, ...]] = []
    for zi, zone in zones:
        ccw = _check_zone(zi, zone, problems)
        if ccw is not None:
            normalised.append(ccw)
            good_zones.append((zi, zone.name, np.asarray(ccw, dtype=np.float64)))
    if grid is not None and grid_ok and timing is not None and airframe is not None:
        _check_dt(timing, grid, airframe, problems)
    if formation is None:
        return problems, tuple(normalised)

    tri0 = np.asarray(formation.leaders_initial_xy_m, dtype=np.float64)
    tri_t = np.asarray(formation.leaders_target_xy_m, dtype=np.float64)
    if (formation.followers_initial_xy_m is None) == (formation.followers_lattice is None):
        both = formation.followers_lattice is not None
        problems.append(
            FieldProblem(
                "formation.followers_lattice",
                formation.followers_lattice,
                "give either followers_initial_xy_m (a list of [x, y]) or followers_lattice "
                f"(a lattice denominator n >= 3), {'not both' if both else 'one is required'}",
            )
        )
    followers = np.asarray(formation.followers_xy_m(), dtype=np.float64).reshape(-1, 2)
    area0 = _signed_area_m2(tri0)
    area_t = _signed_area_m2(tri_t)
    initial_ok = abs(area0) > AREA_TOLERANCE_M2
    target_ok = abs(area_t) > AREA_TOLERANCE_M2
    if not initial_ok:
        problems.append(
            FieldProblem(
                "formation.leaders_initial_xy_m",
                _as_list(tri0),
                f"degenerate initial triangle (area {abs(area0):.3g} m^2)",
            )
        )
    if not target_ok:
        problems.append(
            FieldProblem(
                "formation.leaders_target_xy_m",
                _as_list(tri_t),
                f"degenerate target triangle (area {abs(area_t):.3g} m^2)",
            )
        )
    if initial_ok and target_ok and (area0 > 0.0) != (area_t > 0.0):
        problems.append(
            FieldProblem(
                "formation.leaders_target_xy_m",
                _as_list(tri_t),
                "the target triangle has the opposite orientation to the initial one: the "
                "formation would have to flip (pass through a degenerate triangle)",
            )
        )
        target_ok = False
    if grid is not None and grid_ok:
        _check_leaders_on_grid("leaders_initial_xy_m", tri0, grid, problems)
        _check_leaders_on_grid("leaders_target_xy_m", tri_t, grid, problems)
    margin = safety.epsilon_m + safety.delta_m if safety is not None else 0.0
    _check_zone_clearance("leaders_initial_xy_m", "initial", tri0, good_zones, margin, problems)
    _check_zone_clearance("leaders_target_xy_m", "target", tri_t, good_zones, margin, problems)
    if not initial_ok:
        return problems, tuple(normalised)
    inside = _check_followers_inside(tri0, followers, problems)
    if inside and safety is not None:
        _check_theorem1(tri0, tri_t if target_ok else None, followers, safety, problems)
    return problems, tuple(normalised)


# ---- public API -------------------------------------------------------------------------------


def _xy(p: Sequence[float]) -> XY:
    return (float(p[0]), float(p[1]))


def parse_scenario(data: Mapping[str, Any], source: str) -> Scenario:
    """Validate a scenario given as a TOML-shaped dict; `source` names it in errors.

    Raises ScenarioError listing every structural and semantic problem found.
    """
    problems: list[FieldProblem] = []
    parsed: _File | None = None
    try:
        parsed = _File.model_validate(data)
    except ValidationError as err:
        problems.extend(_structural_problems(err))

    tables: dict[str, _Table | None]
    zones: list[tuple[int, _Zone]]
    bumps: list[tuple[int, _Bump]]
    if parsed is not None:
        tables = {key: getattr(parsed, key) for key in _TABLES}
        zones = list(enumerate(parsed.no_fly_zones))
        bumps = list(enumerate(parsed.presence.bumps))
    else:
        # Salvage the well-formed tables so that their semantic problems are reported too.
        raw = data if isinstance(data, Mapping) else {}
        tables = {
            key: _try_table(model, raw[key]) if key in raw else None
            for key, model in _TABLES.items()
        }
        zones = []
        raw_zones = raw.get("no_fly_zones", [])
        if isinstance(raw_zones, list):
            for zi, rz in enumerate(raw_zones):
                z = _try_table(_Zone, rz)
                if isinstance(z, _Zone):
                    zones.append((zi, z))
        bumps = []
        raw_presence = raw.get("presence", {})
        raw_bumps = raw_presence.get("bumps", []) if isinstance(raw_presence, Mapping) else []
        if isinstance(raw_bumps, list):
            for bi, rb in enumerate(raw_bumps):
                b = _try_table(_Bump, rb)
                if isinstance(b, _Bump):
                    bumps.append((bi, b))

    def table(key: str, model: type[_T]) -> _T | None:
        value = tables.get(key)
        return value if isinstance(value, model) else None

    formation = table("formation", _Formation)
    safety = table("safety", _Safety)
    grid = table("grid", _Grid)
    timing = table("timing", _Timing)
    airframe = table("airframe", _Airframe)
    semantic, normalised_zones = _semantic_problems(
        formation, safety, grid, timing, zones, bumps, airframe
    )
    problems.extend(semantic)
    if problems or parsed is None:
        raise ScenarioError(source, problems)

    f = parsed
    return Scenario(
        name=f.name,
        description=f.description,
        leaders_initial_xy_m=(
            _xy(f.formation.leaders_initial_xy_m[0]),
            _xy(f.formation.leaders_initial_xy_m[1]),
            _xy(f.formation.leaders_initial_xy_m[2]),
        ),
        leaders_target_xy_m=(
            _xy(f.formation.leaders_target_xy_m[0]),
            _xy(f.formation.leaders_target_xy_m[1]),
            _xy(f.formation.leaders_target_xy_m[2]),
        ),
        followers_initial_xy_m=tuple(_xy(p) for p in f.formation.followers_xy_m()),
        z_m=float(f.formation.z_m),
        epsilon_m=float(f.safety.epsilon_m),
        delta_m=float(f.safety.delta_m),
        dp_m=float(f.grid.dp_m),
        dt_s=float(f.timing.dt_s),
        zeta_s=float(f.cost.zeta_s),
        zeta_h=float(f.cost.zeta_h),
        cost_model=f.cost.model,
        bounds=Bounds(
            x_min_m=float(f.grid.x_min_m),
            x_max_m=float(f.grid.x_max_m),
            y_min_m=float(f.grid.y_min_m),
            y_max_m=float(f.grid.y_max_m),
        ),
        no_fly_zones=normalised_zones,
        no_fly_zone_names=tuple(z.name for z in f.no_fly_zones),
        presence=PresenceField(
            bumps=tuple(
                PresenceBump(
                    peak=float(b.peak),
                    centre_xy_m=_xy(b.centre_xy_m),
                    sigma_m=float(b.sigma_m),
                    velocity_xy_mps=_xy(b.velocity_xy_mps),
                    cutoff_sigmas=float(b.cutoff_sigmas),
                    t_start_s=float(b.t_start_s),
                    t_end_s=float(b.t_end_s),
                )
                for b in f.presence.bumps
            )
        ),
        airframe=Airframe(
            mass_kg=float(f.airframe.mass_kg),
            max_thrust_n=float(f.airframe.max_thrust_n),
            max_tilt_rad=math.radians(f.airframe.max_tilt_deg),
            max_speed_mps=float(f.airframe.max_speed_mps),
            max_accel_mps2=float(f.airframe.max_accel_mps2),
            max_climb_mps=float(f.airframe.max_climb_mps),
        ),
        home=Home(
            lat_deg=float(f.home.lat_deg),
            lon_deg=float(f.home.lon_deg),
            alt_m=float(f.home.alt_m),
        ),
        planner=PlannerLimits(
            max_expansions=int(f.planner.max_expansions),
            time_limit_s=float(f.planner.time_limit_s),
            max_memory_mb=float(f.planner.max_memory_mb),
            merge_collinear=bool(f.planner.merge_collinear),
            mode=str(f.planner.mode),
            anytime_budget_s=float(f.planner.anytime_budget_s),
        ),
    )


def load_scenario(path: str | Path) -> Scenario:
    """Read, parse and validate a scenario TOML file; raises ScenarioError on any problem."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ScenarioError(
            str(p), [FieldProblem("file", str(p), f"cannot read: {exc.strerror or exc}")]
        ) from exc
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(
            str(p), [FieldProblem("file", str(p), f"TOML syntax error: {exc}")]
        ) from exc
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            str(p), [FieldProblem("file", str(p), f"not UTF-8 text: {exc}")]
        ) from exc
    return parse_scenario(data, str(p))


# ---- resolved form (plan.json) ----------------------------------------------------------------

_RESOLVED = TypeAdapter(Scenario)
# Nested dataclasses of the resolved form, for the unknown-key check of scenario_from_dict.
_NESTED: dict[str, type[Any]] = {
    "bounds": Bounds,
    "airframe": Airframe,
    "home": Home,
    "planner": PlannerLimits,
}


def _unknown_keys(data: Mapping[str, Any]) -> list[FieldProblem]:
    def extra(obj: object, cls: type[Any], path: str) -> list[FieldProblem]:
        if not isinstance(obj, Mapping):
            return []
        known = {f.name for f in dataclasses.fields(cls)}
        return [
            FieldProblem(f"{path}.{k}" if path else str(k), v, "unknown key")
            for k, v in obj.items()
            if k not in known
        ]

    out = extra(data, Scenario, "")
    for key, cls in _NESTED.items():
        out += extra(data.get(key), cls, key)
    presence = data.get("presence")
    out += extra(presence, PresenceField, "presence")
    bumps = presence.get("bumps") if isinstance(presence, Mapping) else None
    if isinstance(bumps, list):
        for i, b in enumerate(bumps):
            out += extra(b, PresenceBump, f"presence.bumps[{i}]")
    return out


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The resolved scenario as a JSON-ready dict (the dataclass fields, tuples as lists).

    Zones are counter-clockwise [[x, y], ...] lists, max_tilt_rad is in radians. Zone and bump
    names of the TOML file are not part of the model and are not included.
    """
    out: dict[str, Any] = _RESOLVED.dump_python(scenario, mode="json")
    return out


def scenario_from_dict(data: Mapping[str, Any], source: str = "<scenario dict>") -> Scenario:
    """Inverse of `scenario_to_dict` (e.g. the "scenario" entry of a plan.json).

    Structural only (every field present, right types, no unknown keys, strings are never
    numbers); the semantic premises were checked when the scenario was first loaded.
    """
    try:
        text = json.dumps(data, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ScenarioError(
            source, [FieldProblem("scenario", None, f"not JSON data: {exc}")]
        ) from exc
    problems = _unknown_keys(data)
    try:
        scenario = _RESOLVED.validate_json(text, strict=True)
    except ValidationError as err:
        problems += _structural_problems(err)
    if problems:
        raise ScenarioError(source, problems)
    return scenario
