"""Figures (PNG, matplotlib Agg): the plan's top view."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Circle

from ground_station.mission import Mission
from ground_station.plan import MissionPlan


def plot_plan_top_view(mission: Mission, plan: MissionPlan, path: Path) -> None:
    """Trunks, inflated trunks, targets with yaw arrows and TSP order, planned legs."""
    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    for trunk in mission.forest.trunks:
        ax.add_patch(Circle((trunk.x_m, trunk.y_m), trunk.radius_m + plan.inflation_m,
                            color="tab:orange", alpha=0.15, lw=0))
        ax.add_patch(Circle((trunk.x_m, trunk.y_m), trunk.radius_m, color="saddlebrown"))
    for leg in plan.legs:
        wp = leg.waypoints_m
        ax.plot(wp[:, 0], wp[:, 1], "-", color="tab:blue", lw=1.2)
        ax.plot(wp[:, 0], wp[:, 1], ".", color="tab:blue", ms=3)
    n = 0
    for leg in plan.legs:
        if leg.after is not None and leg.after[0] == "hold":
            n += 1
            (x, y, _z), yaw = leg.after[1], leg.after[2]
            ax.plot(x, y, "o", color="tab:green", ms=7)
            ax.arrow(x, y, 0.5 * math.cos(yaw), 0.5 * math.sin(yaw), width=0.03,
                     color="tab:green", length_includes_head=True)
            ax.annotate(str(n), (x, y), xytext=(5, 5), textcoords="offset points")
    ax.plot(*plan.start_m[:2], "k^", ms=9, label="start")
    b = mission.forest.bounds_m
    ax.set_xlim(*b.x_m)
    ax.set_ylim(*b.y_m)
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    tsp = plan.tsp
    title = f"{plan.mission}: {len(plan.legs)} legs"
    if tsp:
        title += f", TSP {tsp['method']} tour {tsp['length_m']:.1f} m"
    ax.set_title(title)
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
