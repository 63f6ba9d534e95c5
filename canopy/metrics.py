"""Flight metrics for ``report.json``: the truth against the reference as planned.

Inputs: the flight log (:func:`canopy.recorder.read_flight_log`) — ``truth`` (the simulator's
ground truth of every tick, never the noisy odometry the controller flew on), ``reference``
(the ground station's time-indexed reference p*(t), ψ*(t) *before* any shaping
— the trust-radius clamp — with the segment it belongs to) and ``motors`` (which controller
answered each tick) — plus the mission's ``plan.json`` and forest. World ENU, m; yaw in
degrees at this edge. The *offboard part* is the span of the reference samples (the ground
station publishes them only while it streams setpoints); between two samples the reference
is interpolated linearly to each truth tick (yaw unwrapped), never held.

Definitions (the README's table headers use these names):

- ``tracking_err_rmse_m`` / ``tracking_err_p95_m`` / ``tracking_err_max_m``: ‖p_truth − p*‖
  over the offboard part; ``yaw_tracking_err_rmse_deg``: the wrapped ψ_truth − ψ*.
- ``cross_track_rmse_m`` / ``cross_track_max_m``: distance from the truth to the planned leg
  polylines, only while the reference moves along a navigation leg (its segment is a
  ``path``; not holds, turns in place, scans or orbits).
- ``min_clearance_m``: the vehicle body (its collision radius) to the nearest trunk surface,
  horizontally, over the airborne truth below the trunk tops.
- ``view_pose_err_m`` / ``view_pose_err_deg``: per inspection target, the 95th percentile
  of the position / yaw error to the view pose over its dwell (every tick the reference
  holds that view pose, until the release); ``view_pose_settle_s``: per target, the time
  from the first arrival within 0.10 m (from the start of its approach) to staying within
  5 cm and 3° until the release (None when it never settles).
- ``radial_err_rmse_m`` / ``pointing_err_rmse_deg`` (circle, helix): over the orbit (the
  reference on an ``orbit`` segment), the horizontal distance to the trunk axis minus the
  radius, and the angle between body +x and the bearing to the axis.
- ``altitude_err_max_m`` / ``yaw_coverage_deg`` (scan): over the scan segment, the largest
  altitude error, and how much of the circle of headings body +x swept (1° bins visited
  while the reference turned and in the 3 s after).
- ``fallback_engaged``: whether the runtime-assurance backup answered any tick of the
  flight; ``time_on_primary_s``: sim time the primary controller flew while airborne.

A flight **via a MAVLink mission** (:func:`mission_flight_metrics`; ``plan.json`` holds the
uploaded items, ``mission_items``) has no planned time-indexed reference: the vehicle makes
its own between the items. The reference-time metrics (``tracking_err_*``,
``yaw_tracking_err_rmse_deg``) are None and ``metrics_null_reason`` says why; the others are
measured against the uploaded items, with the reference the vehicle flew (the ``motors``
table) telling only *when* it flew what:

- ``cross_track_rmse_m`` / ``cross_track_max_m``: distance from the truth to the polyline
  through the uploaded items' positions, while the vehicle's reference moves horizontally
  (a leg between items; not the take-off climb, holds, turns in place or the landing);
- ``view_pose_err_m`` / ``view_pose_err_deg`` / ``view_pose_settle_s``: as above, per
  view-pose item; its dwell is every tick the vehicle's reference is at the item's pose
  (within :data:`ITEM_POSE_TOL_M` and :data:`ITEM_YAW_TOL_DEG`: the degE7 rounding of the
  upload), and the settle window starts where the previous target's dwell ended;
- ``min_clearance_m``, ``fallback_engaged``, ``time_on_primary_s``: as for any flight; the
  orbit and scan metrics do not apply (such missions are refused).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from ground_station.geometry import InflatedTrunks, distance_to_polyline_m, horizontal_clearance_m
from protocol.airframe import CONTROL_DT_S
from protocol.forest import Forest
from protocol.frames import wrap_angle_deg, yaw_rad_from_quat_xyzw

FloatArray = npt.NDArray[np.float64]

METRIC_KEYS = (
    "tracking_err_rmse_m", "tracking_err_p95_m", "tracking_err_max_m",
    "yaw_tracking_err_rmse_deg", "cross_track_rmse_m", "cross_track_max_m", "min_clearance_m",
    "view_pose_err_m", "view_pose_err_deg", "view_pose_settle_s", "radial_err_rmse_m",
    "pointing_err_rmse_deg", "altitude_err_max_m", "yaw_coverage_deg", "fallback_engaged",
    "time_on_primary_s")
"""Every key :func:`flight_metrics` returns."""
MISSION_NULL_REASON = (
    "flown via a MAVLink mission: the vehicle generated its own reference between the uploaded "
    "items, so there is no planned time-indexed reference to track (tracking_err_*, "
    "yaw_tracking_err_rmse_deg are null); cross-track and view-pose errors are measured "
    "against the uploaded items")
"""``metrics_null_reason`` of a mission flight."""
ITEM_POSE_TOL_M = 0.01
"""The vehicle's reference is at an uploaded item within this, m (degE7 rounds <= 0.6 cm)."""
ITEM_YAW_TOL_DEG = 0.1
"""... and at its yaw within this, deg (the param is a float32 in degrees)."""
MOVING_M = 1e-6
"""The vehicle's reference moves along a leg when it moves more than this horizontally from
one tick to the next, m."""

ARRIVAL_M = 0.10
"""A view pose is reached when the truth is first this close to it, m."""
SETTLED_M = 0.05
SETTLED_DEG = 3.0
"""A view pose is held once the truth stays this close (m, degrees) until the release."""
MAX_GAP_S = 0.25
"""Reference samples further apart than this are not interpolated across (a pause), s."""
AIRBORNE_M = 0.15
"""Truth above this height counts as airborne, m."""


def _col(table: pa.Table, name: str) -> FloatArray:
    return np.asarray(table[name].to_numpy(zero_copy_only=False), dtype=float)


def _wrap_deg(angle_deg: FloatArray) -> FloatArray:
    """:func:`protocol.frames.wrap_angle_deg` of an array, typed as one."""
    return np.asarray(wrap_angle_deg(angle_deg), dtype=np.float64)


def _rmse(x: FloatArray) -> float | None:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else None


def _max(x: FloatArray) -> float | None:
    return float(np.max(np.abs(x))) if len(x) else None


def _p95(x: FloatArray) -> float | None:
    return float(np.percentile(np.abs(x), 95.0)) if len(x) else None


class ReferenceOnTruth:
    """The planned reference interpolated onto the truth ticks of the offboard part."""

    def __init__(self, table: pa.Table, t_truth: FloatArray) -> None:
        t_ref = _col(table, "t_sim_s")
        order = np.argsort(t_ref, kind="stable")
        t_ref = t_ref[order]
        pos = np.column_stack([_col(table, k)[order] for k in ("x_m", "y_m", "z_m")])
        yaw = np.unwrap(_col(table, "yaw_rad")[order])
        segment = _col(table, "segment_index")[order].astype(int)
        kind = np.asarray(table["segment_kind"].to_pylist(), dtype=object)[order]
        target = _col(table, "target_index")[order].astype(int)
        # Ticks inside the span, with a sample before and after no more than MAX_GAP_S apart.
        hi = np.searchsorted(t_ref, t_truth, side="left")
        lo = np.clip(hi - 1, 0, None)
        hi = np.clip(hi, 0, len(t_ref) - 1)
        exact = t_ref[hi] == t_truth
        lo = np.where(exact, hi, lo)
        inside = (t_truth >= t_ref[0]) & (t_truth <= t_ref[-1])
        inside &= exact | (t_ref[hi] - t_ref[lo] <= MAX_GAP_S)
        self.mask = inside
        span = t_ref[hi] - t_ref[lo]
        w = np.where(span > 0, (t_truth - t_ref[lo]) / np.where(span > 0, span, 1.0), 0.0)
        w = np.clip(w, 0.0, 1.0)[inside]
        lo_i, hi_i = lo[inside], hi[inside]
        self.pos = pos[lo_i] + (pos[hi_i] - pos[lo_i]) * w[:, None]
        self.yaw_deg = np.degrees(yaw[lo_i] + (yaw[hi_i] - yaw[lo_i]) * w)
        # The segment of the sample at or before the tick (segments change at a sample).
        self.segment = segment[lo_i]
        self.target = target[lo_i]
        self.kind = kind[lo_i]


def flight_metrics(log: dict[str, pa.Table], plan: dict[str, Any], forest: Forest, *,
                   body_radius_m: float, orbit_centres: list[tuple[float, float, float]],
                   targets_total: int = 0) -> dict[str, Any]:
    """Compute the metrics of the module docstring for one flight.

    Args:
        log: The flight log tables (``truth``, ``reference`` and ``motors`` are used).
        plan: ``plan.json`` as written by the ground station.
        forest: The forest flown in.
        body_radius_m: The vehicle's collision radius, m.
        orbit_centres: (x, y, radius) of each circle/helix task, world ENU, m.
        targets_total: The mission's number of inspection targets.

    Returns:
        Every key of :data:`METRIC_KEYS` (None where it does not apply).
    """
    out: dict[str, Any] = dict.fromkeys(METRIC_KEYS)
    truth = _Truth.of(log)
    if truth is None:
        return out
    t, pos, yaw = truth.t, truth.pos, truth.yaw_deg
    out.update(truth.common(log, forest, body_radius_m))
    table = log.get("reference")
    if table is None or table.num_rows == 0:
        return out
    ref = ReferenceOnTruth(table, t)
    if not ref.mask.any():
        return out
    p, y, t_on = pos[ref.mask], yaw[ref.mask], t[ref.mask]
    err = np.linalg.norm(p - ref.pos, axis=1)
    yaw_err = _wrap_deg(y - ref.yaw_deg)
    out.update(tracking_err_rmse_m=_rmse(err), tracking_err_p95_m=_p95(err),
               tracking_err_max_m=_max(err), yaw_tracking_err_rmse_deg=_rmse(yaw_err))
    legs = [np.asarray(leg["waypoints_m"], dtype=float) for leg in plan.get("legs", [])]
    nav = ref.kind == "path"
    if legs and nav.any():
        cross = np.min(np.stack([distance_to_polyline_m(p[nav], leg) for leg in legs]), axis=0)
        out.update(cross_track_rmse_m=_rmse(cross), cross_track_max_m=_max(cross))
    if targets_total:
        out.update(_view_poses(ref, p, y, t_on, targets_total))
    orbit = ref.kind == "orbit"
    if orbit_centres and orbit.any():
        radial, pointing = [], []
        for cx, cy, radius in orbit_centres:
            ring = orbit & (np.abs(np.hypot(ref.pos[:, 0] - cx, ref.pos[:, 1] - cy) - radius)
                            < 1e-3)
            if ring.any():
                radial.append(np.hypot(p[ring, 0] - cx, p[ring, 1] - cy) - radius)
                bearing = np.degrees(np.arctan2(cy - p[ring, 1], cx - p[ring, 0]))
                pointing.append(_wrap_deg(y[ring] - bearing))
        if radial:
            out.update(radial_err_rmse_m=_rmse(np.concatenate(radial)),
                       pointing_err_rmse_deg=_rmse(np.concatenate(pointing)))
    scan = ref.kind == "scan"
    if scan.any():
        out["altitude_err_max_m"] = _max(p[scan, 2] - ref.pos[scan, 2])
        window = (t_on >= t_on[scan].min()) & (t_on <= t_on[scan].max() + 3.0)
        bins = np.unique(np.floor(np.mod(y[window], 360.0)).astype(int) % 360)
        out["yaw_coverage_deg"] = float(len(bins))
    return out


class _Truth:
    """The truth of a flight, in time order: sim time (s), position (world ENU, m), yaw
    (ENU, deg), step ids."""

    def __init__(self, truth: pa.Table) -> None:
        t = _col(truth, "t_sim_s")
        order = np.argsort(t, kind="stable")
        self.t = t[order]
        self.pos = np.column_stack([_col(truth, k)[order] for k in ("x_m", "y_m", "z_m")])
        quat_xyzw = np.column_stack([_col(truth, k)[order] for k in ("qx", "qy", "qz", "qw")])
        self.yaw_deg = np.degrees(np.asarray(yaw_rad_from_quat_xyzw(quat_xyzw),
                                             dtype=np.float64))
        self.step_id = _col(truth, "step_id")[order].astype(np.int64) \
            if "step_id" in truth.column_names else np.round(self.t / CONTROL_DT_S).astype(
                np.int64)
        self.airborne = self.pos[:, 2] > AIRBORNE_M

    @classmethod
    def of(cls, log: dict[str, pa.Table]) -> _Truth | None:
        truth = log.get("truth")
        return None if truth is None or truth.num_rows == 0 else cls(truth)

    def common(self, log: dict[str, pa.Table], forest: Forest,
               body_radius_m: float) -> dict[str, Any]:
        """``min_clearance_m`` and the fallback metrics: those of any flight."""
        out: dict[str, Any] = {}
        if forest.trunks and self.airborne.any():
            trunks = InflatedTrunks.from_forest(forest, 0.0)
            clearance = horizontal_clearance_m(self.pos[self.airborne], trunks) - body_radius_m
            out["min_clearance_m"] = float(clearance.min())
        out.update(_fallback(log.get("motors"), self.t, self.airborne))
        return out


def mission_flight_metrics(log: dict[str, pa.Table], plan: dict[str, Any], forest: Forest, *,
                           body_radius_m: float, targets_total: int = 0) -> dict[str, Any]:
    """The metrics of a flight via a MAVLink mission (see the module docstring).

    Args:
        log: The flight log tables (``truth`` and ``motors`` are used).
        plan: ``plan.json`` with its ``mission_items`` (world ENU m, yaw ENU degrees).
        forest: The forest flown in.
        body_radius_m: The vehicle's collision radius, m.
        targets_total: The mission's number of inspection targets.

    Returns:
        Every key of :data:`METRIC_KEYS` and ``metrics_null_reason``.
    """
    out: dict[str, Any] = dict.fromkeys(METRIC_KEYS)
    out["metrics_null_reason"] = MISSION_NULL_REASON
    truth = _Truth.of(log)
    if truth is None:
        return out
    out.update(truth.common(log, forest, body_radius_m))
    items = [it for it in plan.get("mission_items") or [] if it.get("pos_world_m") is not None]
    motors = log.get("motors")
    if not items or motors is None or motors.num_rows == 0 or \
            "ref_x_m" not in motors.column_names:
        out["metrics_null_reason"] = MISSION_NULL_REASON + (
            "; the flight log has no uploaded items or no reference flown by the vehicle, so "
            "the item metrics are null too")
        return out
    # The reference the vehicle flew at each truth tick (the command answering that state).
    step = _col(motors, "step_id").astype(np.int64)
    order = np.argsort(step, kind="stable")
    step = step[order]
    has = np.asarray(motors["has_reference"].to_pylist(), dtype=bool)[order]
    ref_all = np.column_stack([_col(motors, k)[order] for k in ("ref_x_m", "ref_y_m", "ref_z_m")])
    ref_yaw_all = np.degrees(_col(motors, "ref_yaw_rad")[order])
    at = np.clip(np.searchsorted(step, truth.step_id), 0, len(step) - 1)
    on = (step[at] == truth.step_id) & has[at]
    ref, ref_yaw = ref_all[at], ref_yaw_all[at]
    prev = np.clip(at - 1, 0, None)
    moved = np.linalg.norm(ref_all[at, :2] - ref_all[prev, :2], axis=1) > MOVING_M
    leg = on & moved & (at > 0) & has[prev]
    polyline = np.asarray([it["pos_world_m"] for it in items], dtype=float)
    if leg.any() and len(polyline) >= 2:
        cross = distance_to_polyline_m(truth.pos[leg], polyline)
        out.update(cross_track_rmse_m=_rmse(cross), cross_track_max_m=_max(cross))
    if targets_total:
        out.update(_mission_view_poses(items, truth, on, ref, ref_yaw, targets_total))
    return out


def _mission_view_poses(items: list[dict[str, Any]], truth: _Truth,  # noqa: PLR0917
                        on: npt.NDArray[np.bool_], ref: FloatArray, ref_yaw: FloatArray,
                        targets_total: int) -> dict[str, Any]:
    """Per target: the dwell at its view-pose item (the vehicle's reference at its pose)."""
    err_m: list[float | None] = []
    err_deg: list[float | None] = []
    settle: list[float | None] = []
    window_from = -np.inf  # the settle window starts where the previous dwell ended
    for k in range(targets_total):
        item = next((it for it in items if it.get("target") == k), None)
        if item is None or item.get("yaw_deg") is None:
            err_m.append(None)
            err_deg.append(None)
            settle.append(None)
            continue
        pose = np.asarray(item["pos_world_m"], dtype=float)
        pose_yaw = float(item["yaw_deg"])
        dwell = on & (np.linalg.norm(ref - pose, axis=1) <= ITEM_POSE_TOL_M) & (
            np.abs(_wrap_deg(ref_yaw - pose_yaw)) <= ITEM_YAW_TOL_DEG)
        if not dwell.any():
            err_m.append(None)
            err_deg.append(None)
            settle.append(None)
            continue
        end = float(truth.t[dwell].max())
        window = (truth.t > window_from) & (truth.t <= end)
        window_from = end
        e_m, e_deg, s = _pose_errors(truth.pos, truth.yaw_deg, truth.t, dwell, window,
                                     pose, pose_yaw)
        err_m.append(e_m)
        err_deg.append(e_deg)
        settle.append(s)
    return {"view_pose_err_m": err_m, "view_pose_err_deg": err_deg,
            "view_pose_settle_s": settle}


def _pose_errors(p: FloatArray, y: FloatArray, t: FloatArray,  # noqa: PLR0917
                 dwell: npt.NDArray[np.bool_], window: npt.NDArray[np.bool_],
                 pose: FloatArray, pose_yaw: float,
                 ) -> tuple[float | None, float | None, float | None]:
    """One view pose: the p95 position and yaw errors over ``dwell`` and the settle time,
    from the first arrival within :data:`ARRIVAL_M` in ``window`` to staying within
    :data:`SETTLED_M` and :data:`SETTLED_DEG` until its end (None if it never settles)."""
    e_m = np.linalg.norm(p[dwell] - pose, axis=1)
    e_deg = np.abs(_wrap_deg(y[dwell] - pose_yaw))
    d_m = np.linalg.norm(p[window] - pose, axis=1)
    d_deg = np.abs(_wrap_deg(y[window] - pose_yaw))
    tw = t[window]
    arrived = np.flatnonzero(d_m < ARRIVAL_M)
    bad = np.flatnonzero((d_m >= SETTLED_M) | (d_deg >= SETTLED_DEG))
    if len(arrived) == 0 or (len(bad) and bad[-1] == len(tw) - 1):
        return _p95(e_m), _p95(e_deg), None
    settled_at = tw[bad[-1] + 1] if len(bad) else tw[0]
    return _p95(e_m), _p95(e_deg), max(0.0, float(settled_at - tw[arrived[0]]))


def _fallback(motors: pa.Table | None, t_truth: FloatArray,
              airborne: npt.NDArray[np.bool_]) -> dict[str, Any]:
    """``fallback_engaged`` and ``time_on_primary_s`` from the motor commands."""
    if motors is None or motors.num_rows == 0 or "fallback" not in motors.column_names:
        return {}
    t_cmd = _col(motors, "t_sim_s")
    fallback = np.asarray(motors["fallback"].to_pylist(), dtype=bool)
    flying = np.isin(np.round(t_cmd / CONTROL_DT_S), np.round(t_truth[airborne] / CONTROL_DT_S))
    return {"fallback_engaged": bool(fallback.any()),
            "time_on_primary_s": float(np.count_nonzero(flying & ~fallback) * CONTROL_DT_S)}


def _view_poses(ref: ReferenceOnTruth, p: FloatArray, y: FloatArray, t: FloatArray,
                targets_total: int) -> dict[str, Any]:
    """Per target: p95 position/yaw error over its dwell and the settle time."""
    err_m: list[float | None] = []
    err_deg: list[float | None] = []
    settle: list[float | None] = []
    for k in range(targets_total):
        dwell = ref.target == k
        if not dwell.any():
            err_m.append(None)
            err_deg.append(None)
            settle.append(None)
            continue
        pose, pose_yaw = ref.pos[dwell][-1], float(ref.yaw_deg[dwell][-1])
        # From the start of the approach (the segment before the hold) to the release.
        first = int(ref.segment[dwell][0])
        window = (ref.segment >= first - 1) & (t <= t[dwell].max())
        e_m, e_deg, s = _pose_errors(p, y, t, dwell, window, pose, pose_yaw)
        err_m.append(e_m)
        err_deg.append(e_deg)
        settle.append(s)
    return {"view_pose_err_m": err_m, "view_pose_err_deg": err_deg,
            "view_pose_settle_s": settle}


def fleet_separation_m(truths: list[pa.Table]) -> float | None:
    """The least distance between two vehicles of a fleet at one instant, from the truth, m.

    ``truths``: each vehicle's ``truth`` table. Vehicles are compared on the sim steps every
    vehicle's log holds (``step_id``: the lockstep ticks all vehicles share), over the whole
    log (on the ground too); None with fewer than two vehicles or no common step.
    """
    if len(truths) < 2 or any(t.num_rows == 0 for t in truths):
        return None
    steps = [np.asarray(t["step_id"].to_numpy(zero_copy_only=False), dtype=np.int64)
             for t in truths]
    common = steps[0]
    for s in steps[1:]:
        common = np.intersect1d(common, s)
    if len(common) == 0:
        return None
    positions = []
    for table, s in zip(truths, steps, strict=True):
        # The first row of each common step (a restarted recorder may repeat one).
        unique, first = np.unique(s, return_index=True)
        rows = first[np.searchsorted(unique, common)]
        pos = np.column_stack([_col(table, k) for k in ("x_m", "y_m", "z_m")])
        positions.append(pos[rows])
    least = math.inf
    for i in range(len(positions)):
        for j in range(i):
            least = min(least, float(np.linalg.norm(positions[i] - positions[j], axis=1).min()))
    return least


def reference_span_s(reference: pa.Table) -> tuple[float, float] | None:
    """(first, last) sim time of a vehicle's planned reference, s (None: none recorded)."""
    if reference.num_rows == 0:
        return None
    t = _col(reference, "t_sim_s")
    return float(t.min()), float(t.max())
