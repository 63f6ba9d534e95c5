"""The policy action → motor speed mapping, shared by the training environment and flight.

``rpm_i = rpm_hover · (1 + clip(a_i, −1, 1) / 2)`` (the paper), so a = 0 hovers, a = −1 is
half the hover speed and a = +1 is 1.5 × hover (= the Crazyflie's top speed with
thrust-to-weight 2.25). Motor order and spin directions are those of
:mod:`protocol.airframe`. Works on one action (4,) or a batch (N, 4).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from onboard.controllers.base import MotorRpm
from protocol.airframe import CRAZYFLIE_21, VehicleParams

FloatArray = npt.NDArray[np.float64]


def action_to_rpm(action: npt.ArrayLike, params: VehicleParams = CRAZYFLIE_21) -> FloatArray:
    """Map policy action(s) to commanded motor speeds.

    Non-finite entries are not "fixed" here (a NaN stays NaN) so that the runtime-assurance
    monitor can see the fault; the autopilot decides what to fly instead.

    Args:
        action: (4,) or (N, 4) action, nominally in [−1, 1]; values outside are clipped.
        params: Vehicle parameters (for ``hover_rpm``).

    Returns:
        Same shape, motor speeds in rpm, in [0.5, 1.5] × hover rpm.

    Raises:
        ValueError: if the last axis is not of size 4.
    """
    a = np.asarray(action, dtype=np.float64)
    if a.shape[-1:] != (4,) or a.ndim > 2:
        raise ValueError(f"action must have shape (4,) or (N, 4), got {a.shape}")
    return params.hover_rpm * (1.0 + np.clip(a, -1.0, 1.0) / 2.0)


def action_to_rpm_scalar(action: Sequence[float],
                         params: VehicleParams = CRAZYFLIE_21) -> MotorRpm:
    """:func:`action_to_rpm` of one action in plain floats (the flight path; same numbers).

    Args:
        action: 4 actions, nominally in [−1, 1]; values outside are clipped, NaN stays NaN.
        params: Vehicle parameters (for ``hover_rpm``).

    Returns:
        Motor speeds 0..3, rpm.
    """
    a0, a1, a2, a3 = action
    hover = params.hover_rpm
    # min(max(a, −1), 1) with ``a`` first keeps a NaN (as np.clip does)
    return (hover * (1.0 + min(max(a0, -1.0), 1.0) / 2.0),
            hover * (1.0 + min(max(a1, -1.0), 1.0) / 2.0),
            hover * (1.0 + min(max(a2, -1.0), 1.0) / 2.0),
            hover * (1.0 + min(max(a3, -1.0), 1.0) / 2.0))


def rpm_to_action(motor_rpm: npt.ArrayLike, params: VehicleParams = CRAZYFLIE_21) -> FloatArray:
    """Inverse of :func:`action_to_rpm` (no clipping): ``a = 2·(rpm / rpm_hover − 1)``.

    Useful to express another controller's command as a "last action" in the observation.

    Args:
        motor_rpm: (4,) or (N, 4) motor speeds, rpm.
        params: Vehicle parameters (for ``hover_rpm``).

    Returns:
        Same shape, actions (in [−1, 1] for speeds within the mapping's range).
    """
    rpm = np.asarray(motor_rpm, dtype=np.float64)
    return 2.0 * (rpm / params.hover_rpm - 1.0)
