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

from ground_station.reference import DEFAULT_LIMITS, Limits, Segment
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


ReferenceChecker = Callable[..., dict[str, float]]


def _check_reference(seg: Segment, *, speed_m_s: float, yaw_rate_rad_s: float,
                     limits: Limits = DEFAULT_LIMITS, dt_s: float = 2e-3) -> dict[str, float]:
    """Sample ``seg`` finely; assert that its v*, a*, ψ̇* are the numeric derivatives of its
    p*, v*, ψ* and that every limit holds (jerk, yaw acceleration and yaw jerk numerically);
    return the maxima."""
    n = max(3, math.ceil(seg.duration_s / dt_s) + 1)
    t, h = np.linspace(0.0, seg.duration_s, n, retstep=True)
    pts = [seg.sample_full(float(x)) for x in t]
    pos, vel, acc = (np.array([getattr(p, k) for p in pts]) for k in ("pos", "vel", "acc"))
    yaw, yaw_rate = np.array([p.yaw for p in pts]), np.array([p.yaw_rate for p in pts])
    maxima = {"speed": 0.0, "accel": 0.0, "jerk": 0.0, "yaw_rate": 0.0, "yaw_accel": 0.0,
              "yaw_jerk": 0.0}
    for p in (pts[0], pts[-1]):  # at rest at both ends
        assert np.abs(p.vel).max() == 0.0 and np.abs(p.acc).max() == 0.0 and p.yaw_rate == 0.0
    if seg.duration_s == 0.0:
        return maxima
    central = lambda x: (x[2:] - x[:-2]) / (2 * h)  # noqa: E731
    np.testing.assert_allclose(central(pos), vel[1:-1], atol=1e-5)
    np.testing.assert_allclose(central(yaw), yaw_rate[1:-1], atol=1e-5)
    np.testing.assert_allclose(central(vel), acc[1:-1], atol=2 * limits.jerk_m_s3 * h)
    yaw_accel = np.diff(yaw_rate) / h
    maxima.update(
        speed=float(np.linalg.norm(vel, axis=1).max()),
        accel=float(np.linalg.norm(acc, axis=1).max()),
        jerk=float((np.linalg.norm(np.diff(acc, axis=0), axis=1) / h).max()),
        yaw_rate=float(np.abs(yaw_rate).max()), yaw_accel=float(np.abs(yaw_accel).max()),
        yaw_jerk=float((np.abs(np.diff(yaw_accel)) / h).max()))
    bounds = {"speed": speed_m_s, "accel": limits.accel_m_s2, "jerk": limits.jerk_m_s3,
              "yaw_rate": yaw_rate_rad_s, "yaw_accel": limits.yaw_accel_rad_s2,
              "yaw_jerk": limits.yaw_jerk_rad_s3}
    for name, bound in bounds.items():
        assert maxima[name] <= bound * (1 + 1e-6) + 1e-9, (seg.kind, name, maxima[name], bound)
    return maxima


@pytest.fixture
def check_reference() -> ReferenceChecker:
    """Sample a segment finely: derivatives consistent, every limit held; the maxima."""
    return _check_reference
