"""The vehicle's MAVLink parameters: ONE declared table, read and written through it.

Each :class:`ParamSpec` names a PARAM_VALUE id, where its value lives (an autopilot config
field, a geofence bound, a controller gain), its unit and frame conversion, its range and
its PX4 type. :class:`ParamTable` serves PARAM_REQUEST_LIST / _READ (:meth:`ParamTable.values`)
and PARAM_SET (:meth:`ParamTable.set`) from the same specs, so a value read is the value
written.

============== ============================== ======= =========================================
id             source                         unit    range / conversion
============== ============================== ======= =========================================
``CP_*``       classical controller gains     (gain)  validated by ``PidGains``
MIS_TAKEOFF_ALT ``takeoff_alt_m``             m       (0, 100]
COM_OF_LOSS_T  ``offboard_loss_timeout_s``    s       (0, 3600] (sim time)
COM_DL_LOSS_T  ``gcs_loss_timeout_s``         s       [0, 3600] (0 = off)
COM_FAIL_ACT_T ``gcs_loss_land_delay_s``      s       [0, 3600]
OFB_TRUST_RAD  ``trust_radius_m``             m       (0, 3] (3 m: the RL policy's training radius)
GF_{N,E,D}_*   ``geofence`` (ENU box)         m       local NED (n = y, e = x, d = −z), min < max
RL_INT_EN      RL controller's integrator     0/1     1 on (default), 0 off; with the RL policy
RL_DOB_EN      RL disturbance feed-forward    0/1     1 on (default), 0 off; with the RL policy
RL_POS_ERR_MAX RL controller's error limit    m       [0, 3] (0 = off); with the RL policy
============== ============================== ======= =========================================

(``AutopilotConfig`` checks its own positive fields again. The timeouts count sim time, so
their ceiling leaves room for long timeouts at ``--speed max``.)

Every parameter is ``MAV_PARAM_TYPE_REAL32`` on the wire. A PARAM_SET is refused — the value
kept, answered with the unchanged PARAM_VALUE and a STATUSTEXT naming the reason, counted —
when its ``param_type`` is not the parameter's (:meth:`ParamTable.check_type`), when the
value is not finite, outside the range, or inconsistent (a geofence min above its max,
RL_INT_EN or RL_DOB_EN not 0 or 1).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, cast

from pymavlink.dialects.v20 import common as mavlink

from onboard.autopilot import Autopilot
from onboard.controllers.pid import PidGains, param_name
from onboard.failsafe import Geofence
from protocol import frames
from protocol.setpoints import TRAINING_TERMINATION_RADIUS_M, TRUST_RADIUS_PARAM

Reader = Callable[["ParamTable"], float]
Writer = Callable[["ParamTable", float], None]

_AXES_NED = ("NORTH", "EAST", "DOWN")


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """One parameter: id, how to read and write it, unit, range, MAVLink type.

    Attributes:
        name: PARAM_VALUE ``param_id`` (≤ 16 characters).
        read: Current value, in the parameter's unit and frame.
        write: Apply a value (already range-checked); raises ValueError if refused.
        unit: Unit of the value (documentation, tests).
        minimum: Smallest value accepted.
        maximum: Largest value accepted.
        param_type: ``MAV_PARAM_TYPE`` on the wire.
        positive: The minimum itself is refused (the range is (minimum, maximum]).
    """

    name: str
    read: Reader
    write: Writer
    unit: str
    minimum: float = -math.inf
    maximum: float = math.inf
    param_type: int = mavlink.MAV_PARAM_TYPE_REAL32
    positive: bool = False

    def range_text(self) -> str:
        """The accepted range, as interval notation (``(0, 3]``)."""
        return f"{'(' if self.positive else '['}{self.minimum:g}, {self.maximum:g}]"


def _config_param(name: str, field: str, unit: str, maximum: float, *,
                  positive: bool = False) -> ParamSpec:
    """A float field of ``AutopilotConfig``, in [0, maximum] ((0, maximum] if positive)."""

    def read(t: ParamTable) -> float:
        return float(getattr(t.autopilot.config, field))

    def write(t: ParamTable, value: float) -> None:
        changes: dict[str, Any] = {field: value}
        t.autopilot.config = dataclasses.replace(t.autopilot.config, **changes)

    return ParamSpec(name, read, write, unit, minimum=0.0, maximum=maximum, positive=positive)


_MAX_TIMEOUT_S = 3600.0
"""Ceiling of the timeouts, s of sim time."""

_PARAM_TYPE_NAMES = {
    getattr(mavlink, f"MAV_PARAM_TYPE_{n}"): n for n in (
        "UINT8", "INT8", "UINT16", "INT16", "UINT32", "INT32", "UINT64", "INT64", "REAL32",
        "REAL64")}


def _fence_ned(fence: Geofence) -> tuple[list[float], list[float]]:
    """The geofence box as (lower, upper) corners in local NED."""
    a = frames.enu_to_ned(fence.min_world_m)
    b = frames.enu_to_ned(fence.max_world_m)
    return [float(min(u, v)) for u, v in zip(a, b, strict=True)], \
        [float(max(u, v)) for u, v in zip(a, b, strict=True)]


def _fence_param(axis: int, upper: bool) -> ParamSpec:
    """``GF_<AXIS>_MIN`` / ``_MAX``: one bound of the geofence box, local NED."""
    name = f"GF_{_AXES_NED[axis]}_{'MAX' if upper else 'MIN'}"

    def read(t: ParamTable) -> float:
        return _fence_ned(t.autopilot.config.geofence)[int(upper)][axis]

    def write(t: ParamTable, value: float) -> None:
        corners = _fence_ned(t.autopilot.config.geofence)
        corners[int(upper)][axis] = value
        lo_ned, hi_ned = corners
        for i, axis_name in enumerate(_AXES_NED):
            if not lo_ned[i] < hi_ned[i]:
                raise ValueError(f"GF_{axis_name}_MIN must be < GF_{axis_name}_MAX")
        a, b = frames.ned_to_enu(lo_ned), frames.ned_to_enu(hi_ned)
        lo = (float(min(a[0], b[0])), float(min(a[1], b[1])), float(min(a[2], b[2])))
        hi = (float(max(a[0], b[0])), float(max(a[1], b[1])), float(max(a[2], b[2])))
        t.autopilot.config = dataclasses.replace(t.autopilot.config, geofence=Geofence(lo, hi))

    return ParamSpec(name, read, write, "m")


def _gain_param(field: str) -> ParamSpec:
    """``CP_*``: one gain of the classical controller(s), the same on all of them."""

    def read(t: ParamTable) -> float:
        return float(getattr(t.gains, field))

    def write(t: ParamTable, value: float) -> None:
        changes: dict[str, Any] = {field: value}
        t.gains = dataclasses.replace(t.gains, **changes)

    return ParamSpec(param_name(field), read, write, "gain")


AUTOPILOT_PARAMS: tuple[ParamSpec, ...] = (
    _config_param("MIS_TAKEOFF_ALT", "takeoff_alt_m", "m", 100.0, positive=True),
    _config_param("COM_OF_LOSS_T", "offboard_loss_timeout_s", "s", _MAX_TIMEOUT_S,
                  positive=True),
    _config_param("COM_DL_LOSS_T", "gcs_loss_timeout_s", "s", _MAX_TIMEOUT_S),
    _config_param("COM_FAIL_ACT_T", "gcs_loss_land_delay_s", "s", _MAX_TIMEOUT_S),
    _config_param(TRUST_RADIUS_PARAM, "trust_radius_m", "m", TRAINING_TERMINATION_RADIUS_M,
                  positive=True),
    *(_fence_param(axis, upper) for axis in range(3) for upper in (False, True)),
)
"""The autopilot's parameters, in PARAM_VALUE order (after the gains)."""

GAIN_PARAMS: tuple[ParamSpec, ...] = tuple(
    _gain_param(f.name) for f in dataclasses.fields(PidGains)
)
"""The classical controller's gains (present when a controller with ``gains`` is given)."""


class _HasGains(Protocol):
    gains: PidGains


class _RlTunables(Protocol):
    integrator_enabled: bool
    disturbance_observer_enabled: bool
    pos_err_limit_m: float


def _rl_switch_param(name: str, attr: str) -> ParamSpec:
    """A 0/1 switch of the RL controller, PX4 style: ``RL_INT_EN`` (its integral action,
    ``integrator_enabled``), ``RL_DOB_EN`` (its disturbance feed-forward,
    ``disturbance_observer_enabled``); 1 = on for every RL controller of the autopilot."""

    def read(t: ParamTable) -> float:
        return 1.0 if all(getattr(c, attr) for c in t._rl_controllers) else 0.0

    def write(t: ParamTable, value: float) -> None:
        if value not in (0.0, 1.0):
            raise ValueError(f"{name} must be 0 or 1, got {value}")
        for c in t._rl_controllers:
            setattr(c, attr, bool(value))

    # REAL32 on the wire like every parameter of this endpoint (no bytewise integer encoding).
    return ParamSpec(name, read, write, "bool", minimum=0.0, maximum=1.0)


def _pos_err_limit_param() -> ParamSpec:
    """``RL_POS_ERR_MAX``: the largest position error the RL policy sees, m (0: no limit;
    :attr:`onboard.policy.RlController.pos_err_limit_m`)."""

    def read(t: ParamTable) -> float:
        return t._rl_controllers[0].pos_err_limit_m

    def write(t: ParamTable, value: float) -> None:
        for c in t._rl_controllers:
            c.pos_err_limit_m = value

    return ParamSpec("RL_POS_ERR_MAX", read, write, "m", minimum=0.0,
                     maximum=TRAINING_TERMINATION_RADIUS_M)


class ParamTable:
    """The parameters of one vehicle, by id, in PARAM_VALUE order.

    Args:
        autopilot: Whose config the autopilot parameters read and write.
        pid_controllers: Controllers whose ``gains`` are the ``CP_*`` parameters (a write
            applies to all of them); none: no ``CP_*`` parameters.
    """

    def __init__(self, autopilot: Autopilot, pid_controllers: Sequence[object] = ()) -> None:
        self.autopilot = autopilot
        self._pids = cast(list[_HasGains], [p for p in pid_controllers if hasattr(p, "gains")])
        self._rl_controllers = cast(list[_RlTunables], [
            c for c in (autopilot.primary, autopilot.fallback)
            if c is not None and hasattr(c, "integrator_enabled")])
        specs = (GAIN_PARAMS if self._pids else ()) + AUTOPILOT_PARAMS + (
            (_rl_switch_param("RL_INT_EN", "integrator_enabled"),
             _rl_switch_param("RL_DOB_EN", "disturbance_observer_enabled"),
             _pos_err_limit_param()) if self._rl_controllers else ())
        self.specs: dict[str, ParamSpec] = {s.name: s for s in specs}
        self.names: list[str] = list(self.specs)

    @property
    def gains(self) -> PidGains:
        """The gains of the (first) classical controller."""
        return self._pids[0].gains

    @gains.setter
    def gains(self, new: PidGains) -> None:
        for pid in self._pids:
            pid.gains = new

    def values(self) -> dict[str, float]:
        """Every parameter, id → current value, in PARAM_VALUE order."""
        return {name: spec.read(self) for name, spec in self.specs.items()}

    def get(self, name: str) -> float:
        """One parameter's value (KeyError if unknown)."""
        return self.specs[name].read(self)

    def index(self, name: str) -> int:
        """``param_index`` of a parameter."""
        return self.names.index(name)

    def check_type(self, name: str, param_type: int) -> None:
        """Refuse a PARAM_SET whose ``param_type`` is not the parameter's.

        Raises:
            KeyError: Unknown parameter.
            ValueError: Wrong type (the message names the type sent and the one expected).
        """
        expected = self.specs[name].param_type
        if param_type != expected:
            got = _PARAM_TYPE_NAMES.get(param_type, str(param_type))
            raise ValueError(f"type {got}, not {_PARAM_TYPE_NAMES[expected]}")

    def set(self, name: str, value: float) -> None:
        """Set a parameter as PARAM_SET does; a refused value changes nothing.

        Raises:
            KeyError: Unknown parameter.
            ValueError: Value refused (non-finite, out of range, inconsistent); the message
                is short enough for a STATUSTEXT with the parameter's id.
        """
        spec = self.specs[name]
        if not math.isfinite(value):
            raise ValueError(f"{value} is not finite")
        if not spec.minimum <= value <= spec.maximum or (spec.positive and value <= spec.minimum):
            raise ValueError(f"{value:g} not in {spec.range_text()}")
        spec.write(self, float(value))
