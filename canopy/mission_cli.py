"""``canopy mission send|status|abort``, ``canopy plan`` and ``canopy forest generate``."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from protocol.errors import ProtocolError
from protocol.keys import Keys
from protocol.mission_api import decode_reply, encode_request
from protocol.security import Security
from protocol.session import ZenohConfig, open_session


class MissionClientError(RuntimeError):
    """The ground station could not be reached or refused the request."""


def request(endpoint: str, keys: Keys, op: str, timeout_s: float = 5.0,
            security: Security | None = None, **fields: Any) -> dict[str, Any]:
    """Send one mission request to the ground station and return its reply map.

    ``security``: the client's certificate on the secure bus (the endpoint becomes
    ``tls/…``); None: the open bus. ``timeout_s``: how long to wait for an answer, s.
    """
    try:
        session = open_session(ZenohConfig.for_client(endpoint).secured(security))
    except Exception as exc:
        raise MissionClientError(f"cannot reach the stack at {endpoint}: {exc}") from None
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            replies = list(session.get(keys.mission, payload=encode_request(op, **fields),
                                       timeout=timeout_s))
            for reply in replies:
                if reply.ok is not None:
                    try:
                        return decode_reply(reply.ok.payload.to_bytes())
                    except ProtocolError as exc:
                        raise MissionClientError(str(exc)) from None
            time.sleep(0.2)  # the ground station may still be starting
        raise MissionClientError(f"no ground station answered on {keys.mission} "
                                 f"within {timeout_s:.0f} s (is `canopy up` running?)")
    finally:
        session.close()


def print_plan_summary(status: dict[str, Any]) -> None:
    """TSP order, leg lengths and planning times."""
    plan = status.get("plan")
    if not plan:
        return
    tsp = plan.get("tsp")
    if tsp:
        print(f"TSP order {tsp['order']} ({tsp['method']}, exact={tsp['exact']}), "
              f"tour {tsp['length_m']:.2f} m")
    for leg in plan["legs"]:
        print(f"  leg {leg['label']:<32} {leg['length_m']:7.2f} m  planned in "
              f"{leg['planning_s']:.2f} s ({leg['planner']})")
    print(f"planning total {plan['planning_s']:.2f} s, {plan['targets_total']} targets")


def progress_line(status: dict[str, Any]) -> str:
    """One line: phase, task/target label, targets inspected, sim time."""
    return (f"{status['phase']:<18} {status.get('label', ''):<32} targets "
            f"{status.get('targets_inspected', 0)}/{status.get('targets_total', 0)}  "
            f"t_sim {status.get('t_sim_s', 0.0):7.1f} s" + ("  PAUSED" if status.get("paused")
                                                          else ""))


def wait_for_mission(endpoint: str, keys: Keys, timeout_s: float | None = None,
                     show: bool = True, security: Security | None = None) -> dict[str, Any]:
    """Poll status until the mission ends; print a live line; return the final status.

    ``timeout_s``: give up after this long, s (None: never); ``security``: as :func:`request`.
    """
    start = time.monotonic()
    printed_plan = False
    while True:
        status = request(endpoint, keys, "status", security=security)["status"]
        if show and not printed_plan and status.get("plan"):
            print_plan_summary(status)
            printed_plan = True
        if show:
            sys.stdout.write("\r" + progress_line(status))
            sys.stdout.flush()
        if status["phase"] in ("completed", "aborted", "failed"):
            if show:
                sys.stdout.write("\n")
            return status
        if timeout_s is not None and time.monotonic() - start > timeout_s:
            if show:
                sys.stdout.write("\n")
            raise MissionClientError(f"mission did not finish within {timeout_s:.0f} s")
        time.sleep(0.5)


def plan_to_dir(mission_path: Path, out_dir: Path, leg_budget_s: float, seed: int,
                convergence_checks: int | None = None) -> int:
    """``canopy plan``: plan only; write plan.json and a top-view PNG.

    ``convergence_checks``: see :func:`ground_station.plan.plan_mission`; None: its
    default; 0: every leg refines for its whole ``leg_budget_s`` (s).
    """
    from ground_station.mission import MissionFileError, load_mission
    from ground_station.plan import plan_mission, plan_to_json
    from ground_station.rrt import PlanningError

    try:
        mission = load_mission(mission_path)
    except MissionFileError as exc:
        print(f"canopy plan: {exc}", file=sys.stderr)
        return 2
    try:
        options: dict[str, Any] = {}
        if convergence_checks is not None:
            options["convergence_checks"] = convergence_checks if convergence_checks > 0 else None
        plan = plan_mission(mission, leg_budget_s=leg_budget_s, seed=seed, **options)
    except PlanningError as exc:
        print(f"canopy plan: {exc}", file=sys.stderr)
        return 1
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "plan.json").write_text(json.dumps(plan_to_json(plan), indent=1))
    from canopy.figures import plot_plan_top_view

    plot_plan_top_view(mission, plan, out_dir / "plan_top_view.png")
    print_plan_summary({"plan": {"tsp": plan.tsp, "planning_s": plan.planning_s,
                                 "targets_total": plan.targets_total,
                                 "legs": [{"label": leg.label, "length_m": leg.length_m,
                                           "planning_s": leg.planning_s,
                                           "planner": leg.planner} for leg in plan.legs]}})
    print(f"wrote {out_dir / 'plan.json'} and {out_dir / 'plan_top_view.png'}")
    return 0
