"""Flight metrics for ``report.json``, computed from a flight log, its plan and its forest.

All positions world ENU (m), yaw in degrees at this edge. Definitions:

- ``pos_err_*`` / ``yaw_err_*``: vehicle vs the *current reference* — the newest setpoint the
  ground station had sent at each state's sim time — over the offboard part of the flight.
- ``cross_track_*``: distance from the vehicle to the planned navigation legs (the union of
  their polylines), over the states flown while the reference was on a leg (a setpoint that
  lies on a leg polyline within 2 cm).
- ``min_clearance_m``: the vehicle body (its collision radius) to the nearest trunk surface,
  horizontally, over the airborne states below the trunk tops
  (:func:`ground_station.geometry.horizontal_clearance_m`).
- ``view_pose_err_m`` / ``view_pose_err_deg``: per inspected target, the mean position/yaw
  error over the last ``dwell_s`` of sim time its view pose was the reference (the dwell that
  released the target).
- ``radial_err_rmse_m`` / ``pointing_err_rmse_deg`` (circle, helix): over the orbit (the
  reference on the ring and moving along it), the horizontal distance to the trunk axis
  minus the radius, and the angle between body +x and the bearing to the axis.
- ``altitude_err_max_m`` / ``yaw_coverage_deg`` (scan): over the scan, the largest altitude
  error, and how much of the circle of headings body +x swept (the number of 1° bins visited
  while the reference turned and in the 3 s after).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from ground_station.geometry import InflatedTrunks, distance_to_polyline_m, horizontal_clearance_m
from protocol.forest import Forest
from protocol.frames import wrap_angle_deg, yaw_rad_from_quat_xyzw

FloatArray = npt.NDArray[np.float64]


def _col(table: pa.Table, name: str) -> FloatArray:
    return np.asarray(table[name].to_numpy(zero_copy_only=False), dtype=float)


def _wrap_deg(angle_deg: FloatArray) -> FloatArray:
    """:func:`protocol.frames.wrap_angle_deg` of an array, typed as one."""
    return np.asarray(wrap_angle_deg(angle_deg), dtype=np.float64)


def _rmse(x: FloatArray) -> float | None:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else None


def _max(x: FloatArray) -> float | None:
    return float(np.max(np.abs(x))) if len(x) else None


def flight_metrics(log: dict[str, pa.Table], plan: dict[str, Any], forest: Forest, *,
                   body_radius_m: float, task_kinds: list[str],
                   orbit_centres: list[tuple[float, float, float]]) -> dict[str, Any]:
    """Compute the error, clearance and behaviour metrics of one flight.

    Args:
        log: The flight log tables (:func:`canopy.recorder.read_flight_log`).
        plan: ``plan.json`` as written by the ground station.
        forest: The forest flown in.
        body_radius_m: The vehicle's collision radius, m.
        task_kinds: The mission's task kinds, in order.
        orbit_centres: (x, y, radius) of each circle/helix task, world ENU, m.

    Returns:
        A dict with the keys of the module docstring (None where not applicable).
    """
    out: dict[str, Any] = dict.fromkeys(
        ("pos_err_rmse_m", "pos_err_max_m", "yaw_err_rmse_deg", "yaw_err_max_deg",
         "cross_track_rmse_m", "cross_track_max_m", "min_clearance_m", "view_pose_err_m",
         "view_pose_err_deg", "radial_err_rmse_m", "pointing_err_rmse_deg",
         "altitude_err_max_m", "yaw_coverage_deg"))
    states, setpoints = log["states"], log["setpoints"]
    if states.num_rows == 0:
        return out
    t = _col(states, "t_sim_s")
    pos = np.column_stack([_col(states, "x_m"), _col(states, "y_m"), _col(states, "z_m")])
    quat_xyzw = np.column_stack([_col(states, k) for k in ("qx", "qy", "qz", "qw")])
    yaw = np.degrees(yaw_rad_from_quat_xyzw(quat_xyzw))
    airborne = pos[:, 2] > 0.15
    if forest.trunks and airborne.any():
        trunks = InflatedTrunks.from_forest(forest, 0.0)
        clearance = horizontal_clearance_m(pos[airborne], trunks) - body_radius_m
        out["min_clearance_m"] = float(clearance.min())
    if setpoints.num_rows == 0:
        return out
    ts = _col(setpoints, "t_sim_s")
    order = np.argsort(ts, kind="stable")
    ts = ts[order]
    ref = np.column_stack([_col(setpoints, "x_m"), _col(setpoints, "y_m"),
                           _col(setpoints, "z_m")])[order]
    ref_yaw = np.degrees(_col(setpoints, "yaw_rad"))[order]
    idx = np.searchsorted(ts, t, side="right") - 1
    # While the ground station streams (landing and take-off are the autopilot's own).
    active = (idx >= 0) & airborne & (t <= ts[-1])
    idx = np.clip(idx, 0, None)
    err = np.linalg.norm(pos - ref[idx], axis=1)[active]
    yaw_err = _wrap_deg(yaw - ref_yaw[idx])[active]
    out.update(pos_err_rmse_m=_rmse(err), pos_err_max_m=_max(err),
               yaw_err_rmse_deg=_rmse(yaw_err), yaw_err_max_deg=_max(yaw_err))
    p_act, r_act, y_act, ry_act = pos[active], ref[idx][active], yaw[active], ref_yaw[idx][active]
    # Navigation legs: states whose reference lies on a planned leg polyline.
    legs = [np.asarray(leg["waypoints_m"], dtype=float) for leg in plan.get("legs", [])]
    if legs:
        on_leg = np.min(np.stack([distance_to_polyline_m(r_act, leg) for leg in legs]), axis=0)
        nav = on_leg < 0.02
        if nav.any():
            cross = np.min(np.stack([distance_to_polyline_m(p_act[nav], leg) for leg in legs]),
                           axis=0)
            out.update(cross_track_rmse_m=_rmse(cross), cross_track_max_m=_max(cross))
    # Inspected view poses: the dwell is where the reference sits on the target pose.
    holds = [leg for leg in plan.get("legs", []) if leg.get("hold_pose_m") is not None]
    t_act = t[active]
    pose_m, pose_deg = [], []
    for leg in holds:
        target = np.asarray(leg["hold_pose_m"], dtype=float)
        at = np.linalg.norm(r_act - target, axis=1) < 1e-3
        at &= np.abs(_wrap_deg(ry_act - leg["hold_yaw_deg"])) < 0.01
        if at.any():
            # The dwell that released the target: its last dwell_s of sim time at the pose.
            last = t_act[at].max()
            at &= t_act >= last - float(leg.get("dwell_s") or 0.0)
            pose_m.append(float(np.mean(np.linalg.norm(p_act[at] - target, axis=1))))
            pose_deg.append(float(np.mean(np.abs(_wrap_deg(y_act[at] - leg["hold_yaw_deg"])))))
    if pose_m:
        out.update(view_pose_err_m=pose_m, view_pose_err_deg=pose_deg)
    # Orbits: the reference on the ring of a circle/helix task.
    if orbit_centres:
        radial, pointing = [], []
        for cx, cy, radius in orbit_centres:
            ring = np.abs(np.hypot(r_act[:, 0] - cx, r_act[:, 1] - cy) - radius) < 1e-3
            # ... and moving along it: the orbit itself, not the turn in place before it.
            moving = np.zeros(len(r_act), dtype=bool)
            moving[1:] = np.linalg.norm(np.diff(r_act, axis=0), axis=1) > 1e-6
            ring &= moving
            if ring.any():
                radial.append(np.hypot(p_act[ring, 0] - cx, p_act[ring, 1] - cy) - radius)
                bearing = np.degrees(np.arctan2(cy - p_act[ring, 1], cx - p_act[ring, 0]))
                pointing.append(_wrap_deg(y_act[ring] - bearing))
        if radial:
            out.update(radial_err_rmse_m=_rmse(np.concatenate(radial)),
                       pointing_err_rmse_deg=_rmse(np.concatenate(pointing)))
    # Scan: the reference holds a position while its yaw turns.
    if "scan" in task_kinds:
        moving_yaw = np.abs(np.gradient(np.unwrap(np.radians(ry_act)))) > 1e-5
        still = np.zeros(len(r_act), dtype=bool)
        still[1:] = np.linalg.norm(np.diff(r_act, axis=0), axis=1) < 1e-6
        scan = moving_yaw & still
        if scan.any():
            out["altitude_err_max_m"] = _max(p_act[scan, 2] - r_act[scan, 2])
            # The heading swept while the reference turned, and while the vehicle caught up
            # in the 3 s after it stopped turning.
            window = (t_act >= t_act[scan].min()) & (t_act <= t_act[scan].max() + 3.0)
            bins = np.unique(np.floor(y_act[window] % 360.0).astype(int))
            out["yaw_coverage_deg"] = float(len(bins))
    return out

