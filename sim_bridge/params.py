"""The simulator's own numbers; the airframe itself lives in :mod:`protocol.airframe`."""

from __future__ import annotations

from protocol.airframe import CONTROL_DT_S

PHYSICS_SUBSTEPS = 5
"""Physics steps per control tick: physics at 500 Hz."""

PHYSICS_DT_S = CONTROL_DT_S / PHYSICS_SUBSTEPS
"""One physics step, s."""
