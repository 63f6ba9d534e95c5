"""The precision bars of the hover policy, defined once (``canopy eval`` and the trainer's check).

A random-start episode succeeds when, after 5 s and without a crash, the position error is
below :data:`SUCCESS_POS_M` and the geodesic attitude error below :data:`SUCCESS_ATT_DEG`.
The trainer's in-training check (:func:`training.evaluate.evaluate_batched`) meets every bar
when the success rate is at least :data:`SUCCESS_RATE_MIN`, the hover RMS at most
:data:`HOVER_RMS_M` and the 180° yaw-step excursion at most :data:`YAW_STEP_EXCURSION_M`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

SUCCESS_POS_M = 0.05
"""Final position error of a successful episode, m."""
SUCCESS_ATT_DEG = 3.0
"""Final attitude error of a successful episode, deg."""
SUCCESS_RATE_MIN = 0.99
"""Share of successful random-start episodes, at least."""
HOVER_RMS_M = 0.01
"""Position error RMS while hovering at the target, m, at most."""
YAW_STEP_EXCURSION_M = 0.05
"""Largest position error during a 180° yaw step in place, m, at most."""
TRACK_RMSE_M = 0.05
"""Tracking task: position error RMS to a moving reference (0.5 m/s), m, at most."""


def meets_bars(result: Mapping[str, float]) -> bool:
    """Whether a batched evaluation (``success_rate``, ``hover_rms_m``, ``yaw180_excursion_m``)
    meets every bar; a missing or non-finite number fails."""
    hover = result.get("hover_rms_m", math.nan)
    yaw = result.get("yaw180_excursion_m", math.nan)
    return (result.get("success_rate", 0.0) >= SUCCESS_RATE_MIN
            and math.isfinite(hover) and hover <= HOVER_RMS_M
            and math.isfinite(yaw) and yaw <= YAW_STEP_EXCURSION_M)
