"""Message dataclasses for the vehicle link (sim_bridge <-> onboard).

Frames and units: world frame ENU (x east, y north, z up), body frame FLU (x forward,
y left, z up), metres, seconds, radians, motor speed in revolutions per minute (rpm).
Quaternions are body-to-world, ordered (x, y, z, w) as PyBullet returns them; the order
is in every field name that holds one.

Each message carries a schema version (``SCHEMA_VERSION``, checked on decode), a sequence
number (``step_id``: the lockstep tick it belongs to) and its sim timestamp (``t_sim_s``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Rpm4 = tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class VehicleState:
    """The vehicle's true state after ``step_id`` control ticks, published by sim_bridge.

    Attributes:
        step_id: Control tick index (100 Hz ticks since the sim started), the lockstep sequence.
        t_sim_s: Sim time of this state, s (``step_id * control period``).
        pos_world_m: Body origin (centre of mass) position in the world ENU frame, m.
        vel_world_m_s: Linear velocity in the world ENU frame, m/s.
        quat_world_xyzw: Attitude, body FLU to world ENU, order (x, y, z, w), unit norm.
        omega_body_rad_s: Angular velocity in the body FLU frame, rad/s.
        motor_rpm: Actual (lagged) speed of motors 0..3, rpm, in the order of
            :mod:`protocol.airframe`.
        in_contact: True while the body touches the ground or a trunk.
        collision: True if a collision (trunk contact, or ground impact above the
            configured speed) happened during the tick that produced this state.
        collision_count: Collisions since the sim started.
        stall_count: Lockstep stalls (no motor command within the wall-clock timeout) so far.
        rejected_commands: Motor commands dropped so far (undecodable, stale, duplicate).
    """

    SCHEMA_VERSION: ClassVar[int] = 1

    step_id: int
    t_sim_s: float
    pos_world_m: Vec3
    vel_world_m_s: Vec3
    quat_world_xyzw: Quat
    omega_body_rad_s: Vec3
    motor_rpm: Rpm4
    in_contact: bool = False
    collision: bool = False
    collision_count: int = 0
    stall_count: int = 0
    rejected_commands: int = 0


@dataclass(frozen=True, slots=True)
class MotorCommand:
    """Commanded motor speeds answering the state of tick ``step_id``, sent by onboard.

    The sim applies it (through the motor lag) from tick ``step_id`` to ``step_id + 1``.
    All-zero rpm means motors stopped.

    It also carries what the autopilot flew this tick, for the flight log: the reference its
    controller tracked (after the trust-radius clamp and any onboard shaping) and whether the
    runtime-assurance backup, not the primary controller, produced the command.

    Attributes:
        step_id: The ``VehicleState.step_id`` this command answers.
        t_sim_s: Sim time of that state, s.
        motor_rpm: Commanded speed of motors 0..3, rpm, each finite and >= 0; the sim clamps
            to the motor's range.
        ref_pos_world_m: The reference position flown, world ENU, m (zeros when none).
        ref_yaw_enu_rad: The reference yaw flown, ENU rad (0 when none).
        has_reference: False while the autopilot flies no reference (on the ground).
        fallback: True when the runtime-assurance backup produced ``motor_rpm``.
    """

    SCHEMA_VERSION: ClassVar[int] = 2

    step_id: int
    t_sim_s: float
    motor_rpm: Rpm4
    ref_pos_world_m: Vec3 = (0.0, 0.0, 0.0)
    ref_yaw_enu_rad: float = 0.0
    has_reference: bool = False
    fallback: bool = False


@dataclass(frozen=True, slots=True)
class PlannedReference:
    """The ground station's planned reference at one sim time, before any shaping.

    Published on ``canopy/<vid>/gs/reference`` each time the ground station samples its
    time-indexed reference (before a lead, a clamp or the trust-radius carrot), so every metric
    can be computed against the reference as planned.

    Attributes:
        seq: Sample counter of this mission (0, 1, …).
        t_sim_s: The vehicle's sim time the sample belongs to, s.
        pos_world_m: Planned position p*(t), world ENU, m.
        yaw_enu_rad: Planned yaw ψ*(t), ENU (counter-clockwise from east), rad.
        segment_index: Index of the reference segment the sample lies on.
        segment_kind: What that segment is, an index into :data:`SEGMENT_KINDS`.
        target_index: The inspection target whose view pose this segment holds, 0-based
            (``-1`` for every other segment).
        vel_world_m_s: Planned velocity v*(t), world ENU, m/s.
        acc_world_m_s2: Planned acceleration a*(t), world ENU, m/s².
        yaw_rate_enu_rad_s: Planned yaw rate ψ̇*(t), ENU rad/s.
    """

    SCHEMA_VERSION: ClassVar[int] = 2

    seq: int
    t_sim_s: float
    pos_world_m: Vec3
    yaw_enu_rad: float
    segment_index: int
    segment_kind: int
    target_index: int
    vel_world_m_s: Vec3 = (0.0, 0.0, 0.0)
    acc_world_m_s2: Vec3 = (0.0, 0.0, 0.0)
    yaw_rate_enu_rad_s: float = 0.0


SEGMENT_KINDS = ("path", "hold", "turn", "scan", "orbit")
"""The kinds of reference segment (``PlannedReference.segment_kind`` indexes this)."""
