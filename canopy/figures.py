"""Figures (PNG, matplotlib Agg): the plan's top view."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.collections import PatchCollection
from matplotlib.patches import Circle

from ground_station.fleet import FleetPlan
from ground_station.mission import Mission
from ground_station.plan import Hold, MissionPlan, build_segments
from protocol.forest import Bounds, Trunk


def _top_view_axes(ax: Axes, bounds: Bounds) -> None:
    """A top view's axes: the forest's bounds, equal scale, world ENU metres."""
    ax.set_xlim(*bounds.x_m)
    ax.set_ylim(*bounds.y_m)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")


def _draw_trunks(ax: Axes, trunks: tuple[Trunk, ...], inflation_m: float) -> None:
    """The trunks (brown) and their inflated margins (faint orange), world ENU metres.

    Two patch collections, not a patch per circle: ``add_patch`` re-computes the axes' data
    limits at every call, which took 0.75 s of the 3 s of a forest flight's figures (the
    paper forest's 200 trunks, drawn in two figures; measured with cProfile).
    """
    ax.add_collection(PatchCollection(
        [Circle((t.x_m, t.y_m), t.radius_m + inflation_m) for t in trunks],
        facecolor="tab:orange", edgecolor="none", alpha=0.15, linewidths=0))
    ax.add_collection(PatchCollection(
        [Circle((t.x_m, t.y_m), t.radius_m) for t in trunks],
        facecolor="saddlebrown", edgecolor="saddlebrown"))


def plot_plan_top_view(mission: Mission, plan: MissionPlan, path: Path) -> None:
    """Trunks, inflated trunks, targets with yaw arrows and TSP order, planned legs."""
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    _draw_trunks(ax, mission.forest.trunks, plan.inflation_m)
    # The whole reference (legs, orbits, holds), sampled every 0.1 s of its nominal time.
    reference = np.array([seg.at(tau)[0] for seg in build_segments(plan)
                          for tau in np.arange(0.0, seg.duration_s + 0.1, 0.1)])
    ax.plot(reference[:, 0], reference[:, 1], "-", color="tab:blue", lw=1.2, label="reference")
    for leg in plan.legs:
        wp = leg.waypoints_m
        ax.plot(wp[:, 0], wp[:, 1], ".", color="tab:blue", ms=3)
    n = 0
    for leg in plan.legs:
        if isinstance(leg.after, Hold):
            n += 1
            (x, y, _z), yaw = leg.after.pos_world_m, leg.after.yaw_enu_rad
            ax.plot(x, y, "o", color="tab:green", ms=7)
            ax.arrow(x, y, 0.5 * math.cos(yaw), 0.5 * math.sin(yaw), width=0.03,
                     color="tab:green", length_includes_head=True)
            ax.annotate(str(n), (x, y), xytext=(5, 5), textcoords="offset points")
    ax.plot(*plan.start_m[:2], "k^", ms=9, label="start")
    _top_view_axes(ax, mission.forest.bounds_m)
    tsp = plan.tsp
    title = f"{plan.mission}: {len(plan.legs)} legs"
    if tsp:
        title += f", TSP {tsp['method']} tour {tsp['length_m']:.1f} m"
    ax.set_title(title)
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_fleet_top_view(mission: Mission, fleet: FleetPlan, path: Path) -> None:
    """Trunks, and every vehicle's reference (its own colour), targets and start."""
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    inflation = fleet.vehicles[0].plan.inflation_m
    _draw_trunks(ax, mission.forest.trunks, inflation)
    colours = plt.get_cmap("tab10")
    for v in fleet.vehicles:
        colour = colours((v.vehicle - 1) % 10)
        reference = np.array([seg.at(tau)[0] for seg in build_segments(v.plan)
                              for tau in np.arange(0.0, seg.duration_s + 0.1, 0.1)])
        ax.plot(reference[:, 0], reference[:, 1], "-", color=colour, lw=1.2,
                label=f"cf{v.vehicle}: {len(v.targets)} targets, {v.duration_s:.0f} s"
                      + (f" (waits {v.wait_s:.1f} s)" if v.wait_s else ""))
        n = 0
        for leg in v.plan.legs:
            if isinstance(leg.after, Hold):
                n += 1
                (x, y, _z), yaw = leg.after.pos_world_m, leg.after.yaw_enu_rad
                ax.plot(x, y, "o", color=colour, ms=6)
                ax.arrow(x, y, 0.5 * math.cos(yaw), 0.5 * math.sin(yaw), width=0.03,
                         color=colour, length_includes_head=True)
                ax.annotate(str(n), (x, y), xytext=(5, 5), textcoords="offset points")
        ax.plot(*v.plan.start_m[:2], "^", color=colour, mec="k", ms=9)
    _top_view_axes(ax, mission.forest.bounds_m)
    title = (f"{fleet.mission}: {len(fleet.vehicles)} vehicles, makespan {fleet.makespan_s:.0f} s, "
             f"min separation {fleet.min_separation_m:.2f} m")
    if fleet.makespan_ratio is not None:
        title += f"\n{fleet.makespan_ratio:.2f} × one vehicle ({fleet.baseline_makespan_s:.0f} s)"
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_flight(flight_dir: Path, out_dir: Path,
                log: dict[str, Any] | None = None) -> list[Path]:
    """The flight's figures from its log folder alone (log + plan.json + forest.toml).

    ``top_view.png``: trunks and inflated trunks, targets with their yaw arrows and visiting
    order, the planned legs, and the flown path coloured by the position error to the current
    reference, with body +x arrows at the inspected targets. ``timeseries.png``: x, y, z and
    yaw against the reference over sim time, and the position and yaw errors. A flight via a
    MAVLink mission has no planned reference: its path is coloured by the distance to the
    polyline through the uploaded items (``plan.json``'s ``mission_items``) instead.
    ``log``: the flight log if already read (:func:`canopy.recorder.read_flight_log`).
    """
    import json

    from matplotlib.collections import LineCollection

    from canopy.recorder import read_flight_log
    from protocol.forest import load_forest
    from protocol.frames import wrap_angle_deg, yaw_rad_from_quat_xyzw

    flight_dir, out_dir = Path(flight_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    log = read_flight_log(flight_dir) if log is None else log
    plan: dict[str, Any] = json.loads((flight_dir / "plan.json").read_text()) \
        if (flight_dir / "plan.json").is_file() else {"legs": [], "inflation_m": 0.0}
    forest = load_forest(flight_dir / "forest.toml")
    # Flown = the truth, against the reference as planned (older logs: odometry, setpoints).
    st = log["truth"] if log["truth"].num_rows else log["states"]
    streamed = log["setpoints"]
    sp = log["reference"] if log["reference"].num_rows else streamed
    if st.num_rows == 0:
        raise ValueError(f"{flight_dir}: the flight log has no vehicle states")
    t = np.asarray(st["t_sim_s"])
    pos = np.column_stack([st["x_m"], st["y_m"], st["z_m"]]).astype(float)
    yaw = np.degrees(yaw_rad_from_quat_xyzw(
        np.column_stack([np.asarray(st[k]) for k in ("qx", "qy", "qz", "qw")])))
    have_ref = sp.num_rows > 0
    if have_ref and sp is log["reference"]:
        # The same interpolation as the metrics: the error plotted is the error measured.
        from canopy.metrics import ReferenceOnTruth

        on = ReferenceOnTruth(sp, t)
        ts, ref, ref_yaw = t[on.mask], on.pos, on.yaw_deg
        active = on.mask
        idx = np.cumsum(active) - 1
        err = np.full(len(t), np.nan)
        err[active] = np.linalg.norm(pos[active] - ref, axis=1)
        idx = np.clip(idx, 0, None)
    elif have_ref:
        order = np.argsort(np.asarray(sp["t_sim_s"]), kind="stable")
        ts = np.asarray(sp["t_sim_s"])[order]
        ref = np.column_stack([sp["x_m"], sp["y_m"], sp["z_m"]]).astype(float)[order]
        ref_yaw = np.degrees(np.asarray(sp["yaw_rad"]))[order]
        idx = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, None)
        active = (np.searchsorted(ts, t, side="right") > 0) & (pos[:, 2] > 0.15) & (t <= ts[-1])
        err = np.where(active, np.linalg.norm(pos - ref[idx], axis=1), np.nan)
    else:
        err = np.full(len(t), np.nan)
    items = [it["pos_world_m"] for it in plan.get("mission_items") or []
             if it.get("pos_world_m") is not None]
    via_items = not have_ref and len(items) >= 2
    if via_items:
        from ground_station.geometry import distance_to_polyline_m

        # the climb to the first item and the descent from the last belong to the path too
        path = np.asarray([[*items[0][:2], 0.0], *items, [*items[-1][:2], 0.0]], dtype=float)
        airborne = pos[:, 2] > 0.15
        err = np.full(len(t), np.nan)
        err[airborne] = distance_to_polyline_m(pos[airborne], path)
    err_label = "distance to the uploaded items (m)" if via_items else "position error (m)"

    # ---------------------------------------------------------------- top view
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    inflation = float(plan.get("inflation_m", 0.0))
    _draw_trunks(ax, forest.trunks, inflation)
    for leg in plan["legs"]:
        wp = np.asarray(leg["waypoints_m"])
        ax.plot(wp[:, 0], wp[:, 1], "--", color="tab:blue", lw=0.8)
    segments = np.stack([pos[:-1, :2], pos[1:, :2]], axis=1)
    colour = np.nan_to_num(err[:-1], nan=0.0)
    lines = LineCollection(list(segments), cmap="viridis", lw=2.0)
    lines.set_array(colour)
    ax.add_collection(lines)
    fig.colorbar(lines, ax=ax, fraction=0.046, pad=0.04, label=err_label)
    n = 0
    for leg in plan["legs"]:
        if leg.get("hold_pose_m") is None:
            continue
        n += 1
        x, y, _z = leg["hold_pose_m"]
        target_yaw = math.radians(leg["hold_yaw_deg"])
        ax.arrow(x, y, 0.6 * math.cos(target_yaw), 0.6 * math.sin(target_yaw), width=0.03,
                 color="tab:green", length_includes_head=True)
        ax.annotate(str(n), (x, y), xytext=(6, 6), textcoords="offset points")
        near = np.linalg.norm(pos[:, :2] - (x, y), axis=1)
        k = int(np.argmin(near))
        if near[k] < 0.3:  # body +x where the vehicle was closest to the view pose
            ax.arrow(pos[k, 0], pos[k, 1], 0.5 * math.cos(math.radians(yaw[k])),
                     0.5 * math.sin(math.radians(yaw[k])), width=0.015, color="tab:red",
                     length_includes_head=True)
    ax.plot(pos[0, 0], pos[0, 1], "k^", ms=9)
    _top_view_axes(ax, forest.bounds_m)
    what = "distance to the mission items" if via_items else "error"
    ax.set_title(f"{plan.get('mission', '')}: planned (dashed), flown (colour = {what}); "
                 "green target yaw, red body +x", fontsize=9)
    fig.tight_layout()
    top = out_dir / "top_view.png"
    fig.savefig(top)
    plt.close(fig)

    # ---------------------------------------------------------------- time series
    fig, axes = plt.subplots(5, 1, figsize=(10, 11), dpi=100, sharex=True)
    names = ("x (m)", "y (m)", "z (m)")
    for k in range(3):
        axes[k].plot(t, pos[:, k], label="flown (truth)")
        if have_ref:
            axes[k].plot(ts, ref[:, k], label="reference (planned)", lw=0.8)
        if streamed.num_rows and streamed is not sp:
            axes[k].step(np.asarray(streamed["t_sim_s"]), np.asarray(streamed[names[k][0] + "_m"]),
                         where="post", label="setpoint (streamed)", lw=0.6, ls="--")
        axes[k].set_ylabel(names[k])
    axes[3].plot(t, yaw, label="flown (truth)")
    if have_ref:
        axes[3].plot(ts, wrap_angle_deg(ref_yaw), label="reference (planned)", lw=0.8)
    axes[3].set_ylabel("yaw (deg)")
    axes[4].plot(t, err, color="tab:red", label=err_label)
    if have_ref:
        yaw_err = np.where(active, np.abs(wrap_angle_deg(yaw - ref_yaw[idx])), np.nan)
        twin = axes[4].twinx()
        twin.plot(t, yaw_err, color="tab:purple", lw=0.8)
        twin.set_ylabel("yaw error (deg)", color="tab:purple")
    axes[4].set_ylabel("to the items (m)" if via_items else "pos error (m)", color="tab:red")
    axes[4].set_xlabel("sim time (s)")
    axes[0].legend(loc="upper right")
    fig.suptitle(f"{plan.get('mission', '')}: flown vs reference")
    fig.tight_layout()
    series = out_dir / "timeseries.png"
    fig.savefig(series)
    plt.close(fig)
    return [top, series]


def plot_fleet_flight(flight_dir: Path, out_dir: Path, vehicle_ids: tuple[str, ...]) -> Path:
    """``top_view.png`` of a fleet flight from its log folder alone: trunks, and per vehicle
    (its own colour) the planned legs (dashed, ``cf<k>/plan.json``), the flown path (the
    truth, solid), its view poses and its start."""
    import json

    from canopy.recorder import read_flight_log
    from protocol.forest import load_forest

    flight_dir, out_dir = Path(flight_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    forest = load_forest(flight_dir / vehicle_ids[0] / "forest.toml")
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    plans = {vid: json.loads((flight_dir / vid / "plan.json").read_text())
             if (flight_dir / vid / "plan.json").is_file() else {"legs": []}
             for vid in vehicle_ids}
    inflation = float(plans[vehicle_ids[0]].get("inflation_m", 0.0))
    _draw_trunks(ax, forest.trunks, inflation)
    colours = plt.get_cmap("tab10")
    for k, vid in enumerate(vehicle_ids):
        colour = colours(k % 10)
        for leg in plans[vid]["legs"]:
            wp = np.asarray(leg["waypoints_m"])
            ax.plot(wp[:, 0], wp[:, 1], "--", color=colour, lw=0.8)
            if leg.get("hold_pose_m") is not None:
                x, y, _z = leg["hold_pose_m"]
                yaw = math.radians(leg["hold_yaw_deg"])
                ax.plot(x, y, "o", color=colour, ms=6)
                ax.arrow(x, y, 0.5 * math.cos(yaw), 0.5 * math.sin(yaw), width=0.03,
                         color=colour, length_includes_head=True)
        try:
            truth = read_flight_log(flight_dir / vid, ("truth",))["truth"]
        except FileNotFoundError:
            continue
        if truth.num_rows:
            pos = np.column_stack([truth["x_m"], truth["y_m"]]).astype(float)
            ax.plot(pos[:, 0], pos[:, 1], "-", color=colour, lw=1.6, label=f"{vid} flown")
            ax.plot(pos[0, 0], pos[0, 1], "^", color=colour, mec="k", ms=9)
    _top_view_axes(ax, forest.bounds_m)
    mission = plans[vehicle_ids[0]].get("mission", "")
    ax.set_title(f"{mission}: {len(vehicle_ids)} vehicles, planned (dashed), flown (solid)",
                 fontsize=9)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    top = out_dir / "top_view.png"
    fig.savefig(top)
    plt.close(fig)
    return top
