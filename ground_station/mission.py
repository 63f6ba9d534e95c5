"""Mission files: the operator's description of an inspection flight (TOML), validated.

Frame and units: world ENU (x east, y north, z up), metres, seconds; yaw in degrees
counter-clockwise from +x (east) in the file, radians inside.

Format::

    name = "forest"
    forest = "forest.toml"          # relative to the mission file
    inflation_m = 0.25              # optional (default DEFAULT_INFLATION_M)
    cruise_speed_m_s = 0.5          # optional
    accel_limit_m_s2 = 0.5          # optional: |a*| of the planned reference (default 0.5)
    jerk_limit_m_s3 = 2.0           # optional: |da*/dt| of the planned reference (default 2.0)
    land = true                     # optional: return to start and land at the end
    release = "hold"                # optional: how an inspection target is released,
                                    # "hold" (default: the view pose held within 0.1 m and
                                    # 5° for dwell_s) or "paper" (the paper's rule: within 1 m)

    [start]
    position_m = [1.0, 1.0]         # spawn on the ground under it ([x, y] or [x, y, z])
    yaw_deg = 0.0

A fleet mission names its vehicles and gives one start pose per vehicle instead of
``[start]`` (vehicle k, ``cfk``, starts at ``starts[k - 1]``)::

    vehicles = 4                    # optional, default 1; at most MAX_FLEET_VEHICLES
    starts = [ { position_m = [0.3, 1.0], yaw_deg = 45.0 },
               { position_m = [1.0, 1.0], yaw_deg = 45.0 }, ... ]   # exactly `vehicles`

A fleet (``vehicles`` > 1) flies exactly one ``inspect`` task, whose targets the ground station
splits across the vehicles (:mod:`ground_station.fleet`); a target may name the vehicle that
must inspect it (``vehicle = 2``), a trunk target needs ``bearing_deg`` (the previous position
is not known before the split), and the start poses lie at least
:data:`protocol.separation.MIN_SEPARATION_M` apart. A one-vehicle mission may use either
``[start]`` or ``starts`` with one pose.

    [[task]]
    kind = "inspect"                # visited in TSP order, each held for dwell_s
    dwell_s = 1.0
    targets = [
      { position_m = [5.0, 5.0, 1.2], yaw_deg = 90.0 },
      { trunk = "t12", distance_m = 1.0, altitude_m = 1.2 },   # bearing_deg optional
    ]

Task kinds and their fields (every field checked; unknown keys refused):

- ``inspect`` / ``view_poses``: ``targets`` (as above), ``dwell_s`` (default 1);
  ``view_poses`` keeps the given order.
- ``scan``: ``position_m`` [x, y, z], ``yaw_rate_deg_s`` (default 20, ≤ 45), ``turns`` (default 1).
- ``circle``: ``trunk`` or ``center_m`` [x, y], ``radius_m`` (0.5), ``altitude_m``,
  ``speed_m_s`` (default 0.3), ``laps`` (default 1).
- ``helix``: ``trunk`` or ``center_m``, ``radius_m`` (0.5), ``z_start_m``, ``z_end_m``
  (different: a helix that neither climbs nor descends is a circle), ``pitch_m`` (climb per
  turn, default 0.3), ``speed_m_s`` (default 0.3).
- ``goto``: ``position_m`` [x, y, z], ``yaw_deg``.

A trunk target (``trunk`` = the trunk's name or its 0-based index in the forest file) is a
view pose ``distance_m`` from the trunk's *axis* (as ``radius_m`` of a circle is), on
``bearing_deg`` (the direction from the trunk to the vehicle; default: the side facing the
previous position), at ``altitude_m``, with body +x pointing at the trunk axis. It is
resolved against the forest by :func:`resolve_target`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from ground_station.reference import DEFAULT_ACCEL_LIMIT_M_S2, DEFAULT_JERK_LIMIT_M_S3, Limits
from protocol.airframe import CRAZYFLIE_21
from protocol.errors import FileFormatError, field_path
from protocol.forest import Forest, ForestFileError, load_forest
from protocol.separation import MIN_SEPARATION_M

#: Tracking margin added to the vehicle's radius for the default inflation, m: about 3× the
#: hover RMS error budget plus the controller's step overshoot (see the onboard issue).
TRACKING_MARGIN_M = 0.15
DEFAULT_INFLATION_M = CRAZYFLIE_21.collision_radius_m + TRACKING_MARGIN_M
DEFAULT_CRUISE_SPEED_M_S = 0.5
#: Largest cruise speed a mission (or an override) may ask for, m/s.
MAX_CRUISE_SPEED_M_S = 2.0
MAX_YAW_RATE_DEG_S = 45.0
#: Largest reference acceleration a mission may ask for, m/s² (~17° of tilt from hover).
MAX_ACCEL_LIMIT_M_S2 = 3.0
#: Largest reference jerk a mission may ask for, m/s³.
MAX_JERK_LIMIT_M_S3 = 30.0
#: Largest fleet a mission may name.
MAX_FLEET_VEHICLES = 8


class MissionFileError(FileFormatError):
    """A mission file that does not follow the format; names the file, field and the rule."""

    kind = "mission"


_CFG = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)
_Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
_Vec2 = Annotated[list[float], Field(min_length=2, max_length=2)]
_TrunkId = str | Annotated[int, Field(ge=0)]


class _PoseTarget(BaseModel):
    model_config = _CFG
    position_m: _Vec3
    yaw_deg: float = Field(ge=-360.0, le=360.0)
    vehicle: int | None = Field(default=None, ge=1)


class _TrunkTarget(BaseModel):
    model_config = _CFG
    trunk: _TrunkId
    distance_m: float = Field(default=1.0, gt=0.0, le=5.0)
    altitude_m: float = Field(gt=0.0)
    bearing_deg: float | None = Field(default=None, ge=-360.0, le=360.0)
    vehicle: int | None = Field(default=None, ge=1)


_Target = _PoseTarget | _TrunkTarget


class _InspectTask(BaseModel):
    model_config = _CFG
    kind: Literal["inspect", "view_poses"]
    targets: list[_Target] = Field(min_length=1)
    dwell_s: float = Field(default=1.0, ge=0.0, le=60.0)


class _ScanTask(BaseModel):
    model_config = _CFG
    kind: Literal["scan"]
    position_m: _Vec3
    yaw_rate_deg_s: float = Field(default=20.0, gt=0.0, le=MAX_YAW_RATE_DEG_S)
    turns: float = Field(default=1.0, gt=0.0, le=10.0)


class _Orbit(BaseModel):
    model_config = _CFG
    trunk: _TrunkId | None = None
    center_m: _Vec2 | None = None
    radius_m: float = Field(default=0.5, gt=0.0, le=5.0)
    speed_m_s: float = Field(default=0.3, gt=0.0, le=2.0)

    @model_validator(mode="after")
    def _one_centre(self) -> _Orbit:
        if (self.trunk is None) == (self.center_m is None):
            raise ValueError("give exactly one of 'trunk' or 'center_m'")
        return self


class _CircleTask(_Orbit):
    kind: Literal["circle"]
    altitude_m: float = Field(gt=0.0)
    laps: float = Field(default=1.0, gt=0.0, le=10.0)


class _HelixTask(_Orbit):
    kind: Literal["helix"]
    z_start_m: float = Field(gt=0.0)
    z_end_m: float = Field(gt=0.0)
    pitch_m: float = Field(default=0.3, gt=0.0, le=2.0)

    @model_validator(mode="after")
    def _climbs(self) -> _HelixTask:
        if abs(self.z_end_m - self.z_start_m) < 1e-3:
            raise ValueError("a helix must climb or descend: z_end_m must differ from "
                             f"z_start_m by at least 1 mm (got {self.z_start_m} and "
                             f"{self.z_end_m}; use a circle task)")
        return self


class _GotoTask(BaseModel):
    model_config = _CFG
    kind: Literal["goto"]
    position_m: _Vec3
    yaw_deg: float = Field(default=0.0, ge=-360.0, le=360.0)


_Task = Annotated[_InspectTask | _ScanTask | _CircleTask | _HelixTask | _GotoTask,
                  Field(discriminator="kind")]


class _Start(BaseModel):
    model_config = _CFG
    position_m: Annotated[list[float], Field(min_length=2, max_length=3)]
    yaw_deg: float = Field(default=0.0, ge=-360.0, le=360.0)


class _MissionModel(BaseModel):
    model_config = _CFG
    name: str = Field(min_length=1)
    forest: str = Field(min_length=1)
    inflation_m: float = Field(default=DEFAULT_INFLATION_M, gt=0.0, le=2.0)
    cruise_speed_m_s: float = Field(default=DEFAULT_CRUISE_SPEED_M_S, gt=0.0,
                                    le=MAX_CRUISE_SPEED_M_S)
    accel_limit_m_s2: float = Field(default=DEFAULT_ACCEL_LIMIT_M_S2, gt=0.0,
                                    le=MAX_ACCEL_LIMIT_M_S2)
    jerk_limit_m_s3: float = Field(default=DEFAULT_JERK_LIMIT_M_S3, gt=0.0,
                                   le=MAX_JERK_LIMIT_M_S3)
    land: bool = True
    release: Literal["hold", "paper"] = "hold"
    vehicles: int = Field(default=1, ge=1, le=MAX_FLEET_VEHICLES)
    start: _Start | None = None
    starts: list[_Start] | None = Field(default=None, min_length=1)
    task: list[_Task] = Field(min_length=1)


TASK_KINDS = ("inspect", "view_poses", "scan", "circle", "helix", "goto")


# ----------------------------------------------------------------------------- values
@dataclass(frozen=True, slots=True)
class PoseTarget:
    """A view pose given directly: position (ENU, m) and yaw (ENU, rad)."""

    pos_world_m: tuple[float, float, float]
    yaw_enu_rad: float
    vehicle: int | None = None
    """The vehicle (1-based) that must inspect it in a fleet mission; None: any."""


@dataclass(frozen=True, slots=True)
class TrunkTarget:
    """A view pose relative to a trunk, resolved against the forest by :func:`resolve_target`."""

    trunk: str | int
    distance_m: float
    altitude_m: float
    bearing_rad: float | None
    vehicle: int | None = None
    """The vehicle (1-based) that must inspect it in a fleet mission; None: any."""


Target = PoseTarget | TrunkTarget


@dataclass(frozen=True, slots=True)
class InspectTask:
    """Visit targets (TSP order for ``inspect``, as given for ``view_poses``), dwell at each."""

    kind: str
    targets: tuple[Target, ...]
    dwell_s: float


@dataclass(frozen=True, slots=True)
class ScanTask:
    """Hold a position and yaw through ``turns`` × 360° at ``yaw_rate_rad_s``."""

    pos_world_m: tuple[float, float, float]
    yaw_rate_rad_s: float
    turns: float
    kind: str = "scan"


@dataclass(frozen=True, slots=True)
class _AroundAxis:
    """What circles and helices share: the axis (a trunk or a point), radius and speed."""

    trunk: str | int | None
    center_xy_m: tuple[float, float] | None
    radius_m: float
    speed_m_s: float


@dataclass(frozen=True, slots=True)
class CircleTask(_AroundAxis):
    """Fly ``laps`` times round the axis at ``radius_m``, constant ``altitude_m``."""

    altitude_m: float
    laps: float
    kind: Literal["circle"] = "circle"


@dataclass(frozen=True, slots=True)
class HelixTask(_AroundAxis):
    """Climb (or descend) round the axis from ``z_start_m`` to ``z_end_m``, ``pitch_m`` a turn."""

    z_start_m: float
    z_end_m: float
    pitch_m: float
    kind: Literal["helix"] = "helix"

    @property
    def turns(self) -> float:
        """Number of turns from ``z_start_m`` to ``z_end_m`` (at least a thousandth)."""
        return max(abs(self.z_end_m - self.z_start_m) / self.pitch_m, 1e-3)


@dataclass(frozen=True, slots=True)
class GotoTask:
    """Fly to a pose."""

    pos_world_m: tuple[float, float, float]
    yaw_enu_rad: float
    kind: str = "goto"


OrbitTask = CircleTask | HelixTask
Task = InspectTask | ScanTask | CircleTask | HelixTask | GotoTask


@dataclass(frozen=True, slots=True)
class StartPose:
    """Where a vehicle starts: on the ground under ``xy_m`` (world ENU, m), heading
    ``yaw_enu_rad`` (ENU, rad)."""

    xy_m: tuple[float, float]
    yaw_enu_rad: float


@dataclass(frozen=True, slots=True)
class Mission:
    """A validated mission, with its forest loaded.

    ``start_xy_m`` / ``start_yaw_enu_rad`` are vehicle 1's start; ``starts`` holds one start
    pose per vehicle when the file gave ``starts`` (empty for a ``[start]`` mission; see
    :attr:`start_poses`).
    """

    name: str
    forest_path: Path
    forest: Forest
    inflation_m: float
    cruise_speed_m_s: float
    land: bool
    start_xy_m: tuple[float, float]
    start_yaw_enu_rad: float
    tasks: tuple[Task, ...]
    release: str = "hold"
    vehicles: int = 1
    starts: tuple[StartPose, ...] = ()
    accel_limit_m_s2: float = DEFAULT_ACCEL_LIMIT_M_S2
    jerk_limit_m_s3: float = DEFAULT_JERK_LIMIT_M_S3

    @property
    def limits(self) -> Limits:
        """The reference's dynamic limits: the file's acceleration and jerk, the default yaw
        limits."""
        return Limits(accel_m_s2=self.accel_limit_m_s2, jerk_m_s3=self.jerk_limit_m_s3)

    @property
    def start_poses(self) -> tuple[StartPose, ...]:
        """One start pose per vehicle (vehicle k at index k − 1)."""
        return self.starts or (StartPose(self.start_xy_m, self.start_yaw_enu_rad),)

    @property
    def is_fleet(self) -> bool:
        """True for a mission of more than one vehicle."""
        return self.vehicles > 1


# ----------------------------------------------------------------------------- loading
def _field(loc: tuple[int | str, ...]) -> str:
    # pydantic's union branch labels in an error location name no field of the file
    return field_path(loc, (*TASK_KINDS, "_PoseTarget", "_TrunkTarget", "_Start", "str", "int"))


def _describe(error: dict[str, Any]) -> str:
    kind = error["type"]
    got = "" if kind == "missing" else f" (got {error.get('input')!r})"
    ctx = error.get("ctx") or {}
    if kind == "extra_forbidden":
        return "unknown key"
    if kind == "missing":
        return "required field is missing"
    if kind == "union_tag_invalid":
        return f"task kind must be one of {', '.join(TASK_KINDS)}{got}"
    if kind == "greater_than":
        return f"must be > {ctx.get('gt')}{got}"
    if kind == "less_than_equal":
        return f"must be <= {ctx.get('le')}{got}"
    if kind == "greater_than_equal":
        return f"must be >= {ctx.get('ge')}{got}"
    if kind == "finite_number":
        return f"must be a finite number{got}"
    if kind in ("too_short", "too_long"):
        return f"wrong number of elements: {error['msg']}{got}"
    return f"{error['msg']}{got}"


def loads_mission(text: str, source: str = "<string>", base_dir: Path | None = None, *,
                  cruise_speed_m_s: float | None = None) -> Mission:
    """Parse and validate a mission from TOML text; load its forest (relative to ``base_dir``).

    ``cruise_speed_m_s`` (m/s), when given, replaces the file's ``cruise_speed_m_s`` before
    validation, so an override meets the same bounds and error messages as the file's value.

    Raises:
        MissionFileError: the mission or its forest is invalid; the message names the file,
            the field and the allowed values.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionFileError(source, [("<toml>", f"not valid TOML: {exc}")]) from None
    if cruise_speed_m_s is not None:
        doc["cruise_speed_m_s"] = cruise_speed_m_s
    try:
        model = _MissionModel.model_validate(doc)
    except ValidationError as exc:
        problems = [(_field(e["loc"]), _describe(dict(e))) for e in exc.errors()]
        raise MissionFileError(source, problems) from None
    forest_path = (base_dir or Path.cwd()) / model.forest
    try:
        forest = load_forest(forest_path)
    except ForestFileError as exc:
        raise MissionFileError(source, [("forest", str(exc))]) from None
    except (OSError, ValueError) as exc:  # ValueError: a path the OS refuses (a NUL byte)
        raise MissionFileError(source, [("forest", f"cannot read {str(forest_path)!r}: "
                                                   f"{exc}")]) from None
    fleet_problems = _check_fleet(model)
    if fleet_problems:
        raise MissionFileError(source, fleet_problems)
    tasks = tuple(_task(t) for t in model.task)
    starts = tuple(StartPose((s.position_m[0], s.position_m[1]), math.radians(s.yaw_deg))
                   for s in (model.starts or ()))
    first = starts[0] if starts else None
    assert model.start is not None or first is not None  # _check_fleet: one of the two
    mission = Mission(
        name=model.name, forest_path=forest_path, forest=forest, inflation_m=model.inflation_m,
        cruise_speed_m_s=model.cruise_speed_m_s, land=model.land,
        start_xy_m=first.xy_m if first is not None else (
            model.start.position_m[0], model.start.position_m[1]),  # type: ignore[union-attr]
        start_yaw_enu_rad=first.yaw_enu_rad if first is not None else math.radians(
            model.start.yaw_deg),  # type: ignore[union-attr]
        tasks=tasks, release=model.release, vehicles=model.vehicles, starts=starts,
        accel_limit_m_s2=model.accel_limit_m_s2, jerk_limit_m_s3=model.jerk_limit_m_s3)
    problems = _check_against_forest(mission) + _check_start_spacing(mission)
    if problems:
        raise MissionFileError(source, problems)
    return mission


def load_mission(path: str | Path, *, cruise_speed_m_s: float | None = None) -> Mission:
    """Read and validate a mission file (its forest path is relative to the file; see
    :func:`loads_mission` for ``cruise_speed_m_s``)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise MissionFileError(str(path), [("<file>", f"cannot read: {exc}")]) from None
    return loads_mission(text, source=str(path), base_dir=path.parent,
                         cruise_speed_m_s=cruise_speed_m_s)


def _check_fleet(model: _MissionModel) -> list[tuple[str, str]]:
    """The fleet rules of the module doc (start poses, tasks, target vehicles)."""
    n = model.vehicles
    problems: list[tuple[str, str]] = []
    if model.start is not None and model.starts is not None:
        problems.append(("starts", "give either 'start' (one vehicle) or 'starts' (one pose "
                                   "per vehicle), not both"))
    elif model.start is None and model.starts is None:
        problems.append(("start", "required field is missing (or 'starts', one start pose "
                                  "per vehicle)"))
    elif model.starts is not None and len(model.starts) != n:
        problems.append(("starts", f"needs one start pose per vehicle: vehicles = {n}, got "
                                   f"{len(model.starts)} start pose(s)"))
    elif model.start is not None and n > 1:
        problems.append(("starts", f"a fleet of {n} vehicles needs 'starts', one start pose "
                                   f"per vehicle ('start' is for one vehicle)"))
    if n > 1:
        for i, task in enumerate(model.task):
            if task.kind != "inspect":
                problems.append((f"task[{i}].kind", f"a fleet mission (vehicles = {n}) flies "
                                                    f"'inspect' tasks only (got {task.kind!r})"))
        if len(model.task) > 1:
            problems.append(("task", f"a fleet mission has exactly one inspect task, whose "
                                     f"targets are split across the vehicles (got "
                                     f"{len(model.task)} tasks)"))
    for i, task in enumerate(model.task):
        for j, target in enumerate(getattr(task, "targets", ())):
            where = f"task[{i}].targets[{j}]"
            if target.vehicle is not None and target.vehicle > n:
                problems.append((f"{where}.vehicle", f"must be <= {n}, the mission's vehicles "
                                                     f"(got {target.vehicle})"))
            if n > 1 and isinstance(target, _TrunkTarget) and target.bearing_deg is None:
                problems.append((f"{where}.bearing_deg", "required in a fleet mission (the "
                                                         "side facing the previous position is "
                                                         "not known before the split)"))
    return problems


def _check_start_spacing(mission: Mission) -> list[tuple[str, str]]:
    """A fleet's start poses (and so its take-off columns) at least MIN_SEPARATION_M apart."""
    problems: list[tuple[str, str]] = []
    if not mission.is_fleet:
        return problems
    for k, pose in enumerate(mission.starts):
        for j in range(k):
            d = math.dist(pose.xy_m, mission.starts[j].xy_m)
            if d < MIN_SEPARATION_M:
                problems.append((f"starts[{k}].position_m",
                                 f"is {d:.3f} m from starts[{j}]: start poses must be at least "
                                 f"{MIN_SEPARATION_M} m apart (the fleet's separation)"))
    return problems


def _vec3(v: list[float]) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _target(t: _PoseTarget | _TrunkTarget) -> Target:
    if isinstance(t, _PoseTarget):
        return PoseTarget(_vec3(t.position_m), math.radians(t.yaw_deg), t.vehicle)
    bearing = None if t.bearing_deg is None else math.radians(t.bearing_deg)
    return TrunkTarget(t.trunk, t.distance_m, t.altitude_m, bearing, t.vehicle)


def _task(t: Any) -> Task:
    if isinstance(t, _InspectTask):
        return InspectTask(t.kind, tuple(_target(x) for x in t.targets), t.dwell_s)
    if isinstance(t, _ScanTask):
        return ScanTask(_vec3(t.position_m), math.radians(t.yaw_rate_deg_s), t.turns)
    if isinstance(t, _GotoTask):
        return GotoTask(_vec3(t.position_m), math.radians(t.yaw_deg))
    centre = None if t.center_m is None else (float(t.center_m[0]), float(t.center_m[1]))
    if isinstance(t, _CircleTask):
        return CircleTask(t.trunk, centre, t.radius_m, t.speed_m_s, t.altitude_m, t.laps)
    return HelixTask(t.trunk, centre, t.radius_m, t.speed_m_s, t.z_start_m, t.z_end_m,
                     t.pitch_m)


def _check_against_forest(mission: Mission) -> list[tuple[str, str]]:
    """Trunk ids exist, positions lie inside the forest bounds."""
    problems: list[tuple[str, str]] = []
    b = mission.forest.bounds_m

    def inside(field: str, xyz: tuple[float, ...]) -> None:
        lo_hi = (b.x_m, b.y_m, b.z_m)
        for axis, (value, (lo, hi)) in enumerate(zip(xyz, lo_hi, strict=False)):
            if not lo <= value <= hi:
                problems.append((f"{field}[{axis}]",
                                 f"must lie in the forest bounds [{lo}, {hi}] (got {value})"))

    def trunk_ok(field: str, trunk: str | int) -> None:
        try:
            mission.forest.trunk_by_id(trunk)
        except (KeyError, IndexError) as exc:
            problems.append((field, str(exc).strip('"')))

    if mission.starts:
        for k, pose in enumerate(mission.starts):
            inside(f"starts[{k}].position_m", pose.xy_m)
    else:
        inside("start.position_m", mission.start_xy_m)
    for i, task in enumerate(mission.tasks):
        where = f"task[{i}]"
        if isinstance(task, InspectTask):
            for j, target in enumerate(task.targets):
                if isinstance(target, PoseTarget):
                    inside(f"{where}.targets[{j}].position_m", target.pos_world_m)
                else:
                    trunk_ok(f"{where}.targets[{j}].trunk", target.trunk)
        elif isinstance(task, ScanTask | GotoTask):
            inside(f"{where}.position_m", task.pos_world_m)
        elif task.trunk is not None:
            trunk_ok(f"{where}.trunk", task.trunk)
        elif task.center_xy_m is not None:
            inside(f"{where}.center_m", task.center_xy_m)
    return problems


def resolve_target(forest: Forest, target: Target,
                   previous_xy_m: tuple[float, float]) -> PoseTarget:
    """The view pose of a target: as given, or computed from its trunk.

    A trunk target sits ``distance_m`` from the trunk axis on ``bearing_rad`` (default: the
    bearing from the trunk towards ``previous_xy_m``), at ``altitude_m``, yawed so body +x
    points at the trunk axis.
    """
    if isinstance(target, PoseTarget):
        return target
    trunk = forest.trunk_by_id(target.trunk)
    bearing = target.bearing_rad
    if bearing is None:
        bearing = math.atan2(previous_xy_m[1] - trunk.y_m, previous_xy_m[0] - trunk.x_m)
    x = trunk.x_m + target.distance_m * math.cos(bearing)
    y = trunk.y_m + target.distance_m * math.sin(bearing)
    yaw = math.atan2(trunk.y_m - y, trunk.x_m - x)
    return PoseTarget((x, y, target.altitude_m), yaw, target.vehicle)


def orbit_centre(forest: Forest, task: OrbitTask) -> tuple[float, float]:
    """The axis (x, y) of a circle or helix, world ENU, m: its trunk's, or ``center_xy_m``."""
    if task.trunk is not None:
        trunk = forest.trunk_by_id(task.trunk)
        return (trunk.x_m, trunk.y_m)
    if task.center_xy_m is None:  # the file format requires one of the two
        raise ValueError(f"{task.kind} task without a trunk or a centre")
    return task.center_xy_m
