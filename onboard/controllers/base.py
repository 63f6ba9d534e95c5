"""The one controller interface of the onboard autopilot: ``(state, reference, t) → four rpm``.

Every controller (the classical cascaded PID, the RL policy) implements :class:`Controller`;
the autopilot only ever calls :meth:`Controller.reset` and :meth:`Controller.compute`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from protocol.messages import VehicleState

Vec3 = tuple[float, float, float]
MotorRpm = tuple[float, float, float, float]
"""Commanded speeds of motors 0..3, rpm, motor order of :mod:`protocol.airframe`."""


@dataclass(frozen=True, slots=True)
class Reference:
    """A pose reference for the controller (world ENU).

    Attributes:
        pos_world_m: Reference position of the centre of mass, world ENU, m.
        yaw_enu_rad: Reference yaw, ENU (counter-clockwise from East), rad.
        vel_world_m_s: Optional velocity feed-forward, world ENU, m/s (None: zero).
        acc_world_m_s2: Optional acceleration feed-forward, world ENU, m/s² (None: zero).
        yaw_rate_enu_rad_s: Optional yaw-rate feed-forward, ENU rad/s (None: zero).
    """

    pos_world_m: Vec3
    yaw_enu_rad: float = 0.0
    vel_world_m_s: Vec3 | None = None
    acc_world_m_s2: Vec3 | None = None
    yaw_rate_enu_rad_s: float | None = None

    def __post_init__(self) -> None:
        """Reject non-finite or mis-sized fields, naming the field."""
        if len(self.pos_world_m) != 3 or not all(math.isfinite(v) for v in self.pos_world_m):
            raise ValueError(
                f"Reference.pos_world_m must be 3 finite numbers, got {self.pos_world_m}"
            )
        if not math.isfinite(self.yaw_enu_rad):
            raise ValueError(f"Reference.yaw_enu_rad must be finite, got {self.yaw_enu_rad}")
        if self.vel_world_m_s is not None and (
            len(self.vel_world_m_s) != 3 or not all(math.isfinite(v) for v in self.vel_world_m_s)
        ):
            raise ValueError(
                f"Reference.vel_world_m_s must be 3 finite numbers, got {self.vel_world_m_s}"
            )
        if self.acc_world_m_s2 is not None and (
            len(self.acc_world_m_s2) != 3 or not all(math.isfinite(v) for v in self.acc_world_m_s2)
        ):
            raise ValueError(
                f"Reference.acc_world_m_s2 must be 3 finite numbers, got {self.acc_world_m_s2}"
            )
        if self.yaw_rate_enu_rad_s is not None and not math.isfinite(self.yaw_rate_enu_rad_s):
            raise ValueError(
                f"Reference.yaw_rate_enu_rad_s must be finite, got {self.yaw_rate_enu_rad_s}")


@runtime_checkable
class Controller(Protocol):
    """A low-level flight controller: vehicle state and pose reference in, motor rpm out."""

    name: str
    """Short identifier (``pid``, ``rl``), as used by ``--controller``."""

    def reset(self) -> None:
        """Forget all internal state (integrators, filters, last action)."""
        ...

    def compute(self, state: VehicleState, reference: Reference, t_sim_s: float) -> MotorRpm:
        """One control tick.

        Args:
            state: The vehicle state of this tick (world ENU, body FLU).
            reference: The pose to fly to.
            t_sim_s: Sim time of this tick, s (``state.t_sim_s`` in flight).

        Returns:
            Commanded motor speeds, rpm, motor order of :mod:`protocol.airframe`. May be
            non-finite on a controller fault; the autopilot's runtime-assurance monitor checks.
        """
        ...
