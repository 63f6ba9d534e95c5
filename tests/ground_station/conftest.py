"""Independent oracles for the exact geometry (ground_station.geometry) and the planner.

Both functions below are convex in the segment parameter t (distance to a convex set, and a
max of convex functions), so a golden-section search finds their minimum over [0, 1] to
machine precision.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
import pytest

from protocol.forest import Forest

_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0

ClearanceOracle = Callable[[np.ndarray, np.ndarray, Forest], npt.NDArray[np.float64]]
PenetrationOracle = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
                             npt.NDArray[np.float64]]


def _golden_min(
    f: Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]], n: int
) -> npt.NDArray[np.float64]:
    lo, hi = np.zeros(n), np.ones(n)
    for _ in range(120):
        m1 = hi - _GOLDEN * (hi - lo)
        m2 = lo + _GOLDEN * (hi - lo)
        left = f(m1) < f(m2)
        hi = np.where(left, m2, hi)
        lo = np.where(left, lo, m1)
    t = (lo + hi) / 2
    return np.minimum(np.minimum(f(t), f(np.zeros(n))), f(np.ones(n)))


def _clearance_to_trunks(a: np.ndarray, b: np.ndarray, forest: Forest) -> npt.NDArray[np.float64]:
    """Exact minimum distance from segment a-b to each solid (uninflated) trunk, m."""
    c = np.array([(t.x_m, t.y_m) for t in forest.trunks])
    r = np.array([t.radius_m for t in forest.trunks])
    h = np.array([t.height_m for t in forest.trunks])

    def dist(t: np.ndarray) -> np.ndarray:
        p = a[None, :] + t[:, None] * (b - a)[None, :]
        rho = np.linalg.norm(p[:, :2] - c, axis=1)
        dr = np.maximum(rho - r, 0.0)
        dz = np.maximum(np.maximum(p[:, 2] - h, -p[:, 2]), 0.0)
        return np.hypot(dr, dz)

    return _golden_min(dist, len(c))


def _penetration(a: np.ndarray, b: np.ndarray, c: np.ndarray, big_r: np.ndarray,
                 top: np.ndarray) -> npt.NDArray[np.float64]:  # fmt: skip
    """min over t of max(rho - R, z - top): < 0 iff the segment enters the open cylinder."""

    def f(t: np.ndarray) -> np.ndarray:
        p = a[None, :] + t[:, None] * (b - a)[None, :]
        rho = np.linalg.norm(p[:, :2] - c, axis=1)
        return np.maximum(rho - big_r, p[:, 2] - top)

    return _golden_min(f, len(c))


@pytest.fixture
def segment_clearance() -> ClearanceOracle:
    """Exact minimum distance from a segment a-b to each solid (uninflated) trunk, m."""
    return _clearance_to_trunks


@pytest.fixture
def segment_penetration() -> PenetrationOracle:
    """min over the segment of max(rho - R, z - top): < 0 iff it enters the open cylinder."""
    return _penetration
