"""Flight conditions: odometry noise, wind and gusts, and an airframe off nominal.

A flight is flown under named conditions. The shipped presets (``ideal``, ``paper``,
``breeze``, ``mismatch``) are TOML files beside this module (``conditions_presets/``); a
user writes their own in the same format and passes its path. Every command that flies
(``canopy fly``, ``canopy bench``, ``canopy up``, ``canopy eval``) takes
``--conditions NAME|FILE.toml``, default :data:`DEFAULT_CONDITIONS`.

Where each part acts (the simulator only; the autopilot keeps believing the nominal
airframe and receives the noisy odometry, as a real vehicle would):

- ``[noise]``: zero-mean Gaussian noise added once, to the odometry the simulator
  publishes on ``vehicle/state`` (never to ``vehicle/truth``): position per axis
  (``pos_m``, m), velocity per axis (``vel_m_s``, m/s), each quaternion component
  (``quat``; the quaternion is renormalised after), body rates per axis
  (``omega_rad_s``, rad/s). The observation builder adds none in flight.
- ``[wind]``: a steady force at the centre of mass, ``force_world_n = [x, y, z]``, world ENU, N.
- ``[gust]``: an Ornstein–Uhlenbeck force per horizontal axis with stationary standard
  deviation ``std_n`` (N) and correlation time ``tau_s`` (s).
- ``[airframe]``: the simulated vehicle's mass, thrust coefficient, yaw-moment coefficient
  and motor time constant scaled by ``mass_scale``, ``kf_scale``, ``km_scale``,
  ``motor_tau_scale``. The inertia stays nominal, and so does the motors' top speed (the
  thrust-to-weight ratio follows from it), as on a real vehicle carrying a small payload.

Every table is optional; a missing table means none of it (a missing key in a present
table takes the neutral value: 0 noise, 0 force, scale 1). Unknown keys, wrong types and
out-of-range values are refused with :class:`ConditionsFileError`, naming the file, the
field and the allowed range.
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from protocol.airframe import VehicleParams

PRESETS = ("ideal", "paper", "breeze", "mismatch")
"""The shipped conditions, by name."""

DEFAULT_CONDITIONS = "paper"
"""The default of every command that flies: the paper's observation noise."""


@dataclass(frozen=True, slots=True)
class Noise:
    """Odometry noise standard deviations (see the module docstring for where it acts)."""

    pos_m: float = 0.0
    vel_m_s: float = 0.0
    quat: float = 0.0
    omega_rad_s: float = 0.0

    @property
    def enabled(self) -> bool:
        """True when any level is non-zero."""
        return any(v > 0 for v in (self.pos_m, self.vel_m_s, self.quat, self.omega_rad_s))


@dataclass(frozen=True, slots=True)
class Wind:
    """Steady wind force plus Ornstein–Uhlenbeck gusts on the horizontal axes, world ENU."""

    force_world_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_n: float = 0.0
    gust_tau_s: float = 2.0

    @property
    def enabled(self) -> bool:
        """True when there is any wind force."""
        return self.gust_std_n > 0 or any(v != 0 for v in self.force_world_n)


@dataclass(frozen=True, slots=True)
class AirframeScale:
    """The simulated airframe relative to nominal (1.0 = nominal)."""

    mass_scale: float = 1.0
    kf_scale: float = 1.0
    km_scale: float = 1.0
    motor_tau_scale: float = 1.0

    @property
    def nominal(self) -> bool:
        """True when every scale is 1."""
        return all(v == 1.0 for v in (self.mass_scale, self.kf_scale, self.km_scale,
                                      self.motor_tau_scale))

    def apply(self, params: VehicleParams) -> VehicleParams:
        """The scaled airframe; the motors' top speed and the inertia stay as in ``params``."""
        if self.nominal:
            return params
        mass = params.mass_kg * self.mass_scale
        kf = params.kf_n_per_rpm2 * self.kf_scale
        # Keep max_rpm = sqrt(t2w·m·g / (4·kf)) fixed: the motor does not know the payload.
        t2w = params.thrust_to_weight * (kf / params.kf_n_per_rpm2) / (mass / params.mass_kg)
        return params.with_changes(
            mass_kg=mass, kf_n_per_rpm2=kf, thrust_to_weight=t2w,
            km_nm_per_rpm2=params.km_nm_per_rpm2 * self.km_scale,
            motor_tau_s=params.motor_tau_s * self.motor_tau_scale)


@dataclass(frozen=True, slots=True)
class FlightConditions:
    """Named flight conditions, resolved (every value present).

    Attributes:
        name: The preset's name, or a user file's stem.
        noise: Odometry noise.
        wind: Steady wind and gusts.
        airframe: The simulated airframe's scales.
        description: One line from the file (optional).
    """

    name: str = "ideal"
    noise: Noise = field(default_factory=Noise)
    wind: Wind = field(default_factory=Wind)
    airframe: AirframeScale = field(default_factory=AirframeScale)
    description: str = ""

    def to_dict(self) -> dict[str, Any]:
        """Every value, for ``report.json`` / ``eval.json`` (JSON-ready)."""
        out = asdict(self)
        out["wind"]["force_world_n"] = list(self.wind.force_world_n)
        return out


class ConditionsFileError(ValueError):
    """A conditions file (or name) that cannot be used; the message names file and field.

    Attributes:
        source: The file path or the given name.
        problems: One line per problem, ``"<field>: <what is allowed> (got ...)"``.
    """

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = tuple(problems)
        lines = "\n  ".join(problems)
        super().__init__(f"invalid flight conditions {source}:\n  {lines}")


# ----------------------------------------------------------------------------- validation

_CONFIG = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class _NoiseModel(BaseModel):
    model_config = _CONFIG
    pos_m: float = Field(default=0.0, ge=0.0, le=0.5)
    vel_m_s: float = Field(default=0.0, ge=0.0, le=1.0)
    quat: float = Field(default=0.0, ge=0.0, le=0.2)
    omega_rad_s: float = Field(default=0.0, ge=0.0, le=2.0)


class _WindModel(BaseModel):
    model_config = _CONFIG
    force_world_n: list[float] = Field(default=[0.0, 0.0, 0.0], min_length=3, max_length=3)


class _GustModel(BaseModel):
    model_config = _CONFIG
    std_n: float = Field(default=0.0, ge=0.0, le=0.1)
    tau_s: float = Field(default=2.0, ge=0.01, le=60.0)


class _AirframeModel(BaseModel):
    model_config = _CONFIG
    mass_scale: float = Field(default=1.0, ge=0.5, le=2.0)
    kf_scale: float = Field(default=1.0, ge=0.5, le=2.0)
    km_scale: float = Field(default=1.0, ge=0.5, le=2.0)
    motor_tau_scale: float = Field(default=1.0, ge=0.0, le=5.0)


class _ConditionsModel(BaseModel):
    model_config = _CONFIG
    description: str = ""
    noise: _NoiseModel | None = None
    wind: _WindModel | None = None
    gust: _GustModel | None = None
    airframe: _AirframeModel | None = None


WIND_FORCE_LIMIT_N = 0.2
"""Largest steady force per axis, N (the vehicle weighs ~0.32 N)."""

_MODELS: dict[str, type[BaseModel]] = {
    "": _ConditionsModel, "noise": _NoiseModel, "wind": _WindModel, "gust": _GustModel,
    "airframe": _AirframeModel,
}


def _allowed_range(table: str, key: str) -> str:
    model = _MODELS.get(table)
    info = model.model_fields.get(key) if model is not None else None
    if info is None:
        return ""
    lo = hi = None
    for meta in info.metadata:
        lo = getattr(meta, "ge", lo)
        hi = getattr(meta, "le", hi)
    return f"[{lo}, {hi}]" if lo is not None and hi is not None else ""


def _describe(error: dict[str, Any]) -> str:
    loc = [str(p) for p in error["loc"]]
    where = ".".join(loc) or "<document>"
    table, key = (loc[0], loc[1]) if len(loc) >= 2 else ("", loc[0] if loc else "")
    got = f" (got {error['input']!r})" if error["type"] != "missing" else ""
    kind = error["type"]
    if kind == "extra_forbidden":
        model = _MODELS.get(table if len(loc) >= 2 else "")
        allowed = ", ".join(model.model_fields) if model is not None else ""
        return f"{where}: unknown key; allowed keys here: {allowed}"
    if kind in {"greater_than_equal", "less_than_equal"}:
        return f"{where}: must lie in {_allowed_range(table, key)}{got}"
    if kind in {"float_type", "float_parsing", "finite_number"}:
        span = _allowed_range(table, key)
        return f"{where}: must be a finite number{' in ' + span if span else ''}{got}"
    if kind in {"too_short", "too_long"}:
        return f"{where}: must be three numbers [x, y, z]{got}"
    if kind in {"model_type", "dict_type"}:
        return f"{where}: must be a table{got}"
    return f"{where}: {error['msg']}{got}"


def loads_conditions(text: str, name: str, source: str = "<string>") -> FlightConditions:
    """Parse and validate conditions from TOML text.

    Raises:
        ConditionsFileError: Not TOML, or a field out of its allowed range / unknown.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConditionsFileError(source, [f"<toml>: not valid TOML: {exc}"]) from None
    try:
        model = _ConditionsModel.model_validate(doc)
    except ValidationError as exc:
        raise ConditionsFileError(source, [_describe(dict(e)) for e in exc.errors()]) from None
    problems = []
    if model.wind is not None:
        for axis, value in zip("xyz", model.wind.force_world_n, strict=True):
            if not abs(value) <= WIND_FORCE_LIMIT_N:
                problems.append(f"wind.force_world_n.{axis}: must lie in "
                                f"[{-WIND_FORCE_LIMIT_N}, {WIND_FORCE_LIMIT_N}] N (got {value})")
    if problems:
        raise ConditionsFileError(source, problems)
    noise = Noise(**model.noise.model_dump()) if model.noise else Noise()
    force = tuple(float(v) for v in model.wind.force_world_n) if model.wind else (0.0,) * 3
    gust = model.gust or _GustModel()
    wind = Wind(force_world_n=(force[0], force[1], force[2]),
                gust_std_n=gust.std_n if model.gust else 0.0, gust_tau_s=gust.tau_s)
    airframe = AirframeScale(**model.airframe.model_dump()) if model.airframe else AirframeScale()
    return FlightConditions(name=name, noise=noise, wind=wind, airframe=airframe,
                            description=model.description)


def preset_path(name: str) -> Path:
    """The shipped TOML file of a preset."""
    return Path(str(resources.files("protocol") / "conditions_presets" / f"{name}.toml"))


def load_conditions(name_or_path: str | Path) -> FlightConditions:
    """A preset by name (``paper``) or a user's TOML file by path (its stem is the name).

    Raises:
        ConditionsFileError: Unknown name, unreadable or invalid file.
    """
    text_name = str(name_or_path)
    if text_name in PRESETS:
        path = preset_path(text_name)
        return loads_conditions(path.read_text(encoding="utf-8"), text_name, str(path))
    path = Path(name_or_path)
    if path.suffix != ".toml":
        raise ConditionsFileError(text_name, [
            f"<name>: not a preset ({', '.join(PRESETS)}) nor a .toml file"])
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConditionsFileError(text_name, [f"<file>: cannot be read: {exc.strerror}"]) from None
    return loads_conditions(text, path.stem, str(path))

