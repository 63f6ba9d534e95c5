"""``canopy mission send|status|abort``, ``canopy plan`` and ``canopy forest generate``."""

from __future__ import annotations

import contextlib
import json
import sys
import time
from pathlib import Path
from typing import Any

import zenoh

from protocol.errors import ProtocolError
from protocol.keys import Keys
from protocol.mission_api import decode_reply, encode_request
from protocol.security import Security
from protocol.session import ZenohConfig, open_session


class MissionClientError(RuntimeError):
    """The ground station could not be reached or refused the request."""


class StackGoneError(MissionClientError):
    """The ground station stopped answering while a client waited for its mission."""


class MissionGoneError(MissionClientError):
    """The mission a client waited for is no longer the ground station's (it restarted, or
    another mission replaced it)."""


GONE_AFTER_S = 3.0
"""A waiting client gives the stack up after this long without an answer, s (wall)."""

STATUS_QUERY_TIMEOUT_S = 1.0
"""How long one status query of a waiting client waits for its answer, s."""

POLL_PERIOD_S = 0.5
"""Wall time between two status queries of a waiting client, s."""


class MissionClient:
    """A client session of the stack's bus for mission requests, kept open between them.

    One session for many requests: opening a session costs a TCP (and on the secure bus a
    TLS) handshake and the router's work of admitting it, which a watcher polling the status
    several times a second should not pay each time. Use as a context manager.

    Args:
        endpoint: The stack's Zenoh endpoint.
        keys: The stack's keys (namespace, vehicle).
        security: The client's certificate on the secure bus (the endpoint becomes
            ``tls/…``); None: the open bus.

    Raises:
        MissionClientError: the stack cannot be reached.
    """

    def __init__(self, endpoint: str, keys: Keys, security: Security | None = None) -> None:
        self.endpoint = endpoint
        self.keys = keys
        try:
            self._session = open_session(ZenohConfig.for_client(endpoint).secured(security))
        except Exception as exc:
            raise MissionClientError(f"cannot reach the stack at {endpoint}: {exc}") from None

    def request(self, op: str, timeout_s: float = 5.0, **fields: Any) -> dict[str, Any]:
        """Send one mission request to the ground station and return its reply map.

        ``timeout_s``: how long to wait for an answer, s (wall).
        """
        keys = self.keys
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            replies = list(self._session.get(keys.mission, payload=encode_request(op, **fields),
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

    def close(self) -> None:
        """Close the session (idempotent)."""
        with contextlib.suppress(zenoh.ZError):
            self._session.close()

    def __enter__(self) -> MissionClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def request(endpoint: str, keys: Keys, op: str, timeout_s: float = 5.0,
            security: Security | None = None, **fields: Any) -> dict[str, Any]:
    """Send one mission request to the ground station over a session of its own and return
    its reply map (:meth:`MissionClient.request`; a caller with many requests keeps a
    :class:`MissionClient`).

    ``security``: the client's certificate on the secure bus (the endpoint becomes
    ``tls/…``); None: the open bus. ``timeout_s``: how long to wait for an answer, s.
    """
    with MissionClient(endpoint, keys, security) as client:
        return client.request(op, timeout_s, **fields)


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


def _query_status(session: zenoh.Session, keys: Keys) -> dict[str, Any] | None:
    """One status request on an open session; None if no ground station answered."""
    replies = session.get(keys.mission, payload=encode_request("status"),
                          timeout=STATUS_QUERY_TIMEOUT_S)
    for reply in replies:
        if reply.ok is not None:
            try:
                return decode_reply(reply.ok.payload.to_bytes())["status"]
            except ProtocolError as exc:
                raise MissionClientError(str(exc)) from None
    return None


def mission_gone_reason(status: dict[str, Any], mission_id: str | None,
                        mission: str | None) -> str | None:
    """Why the waited-for mission is not the ground station's any more (None: it still is).

    With ``mission_id`` (from the submit reply) the ids are compared; from a ground station
    without ids, the mission's name, and an ``idle`` phase means it is gone too.
    """
    phase, current = status.get("phase"), status.get("mission")
    if mission_id is not None and "mission_id" in status:
        if status["mission_id"] == mission_id:
            return None
    elif phase != "idle" and (mission is None or current == mission):
        return None
    if phase == "idle" or current is None:
        return "the ground station reports no mission (it was restarted?)"
    return f"the ground station now runs another mission ({current!r}, {phase})"


def wait_for_mission(endpoint: str, keys: Keys, timeout_s: float | None = None,
                     show: bool = True, *, mission_id: str | None = None,
                     mission: str | None = None,
                     security: Security | None = None) -> dict[str, Any]:
    """Poll status until the mission ends; print a live line; return the final status.

    Args:
        endpoint: The stack's Zenoh endpoint.
        keys: The stack's keys.
        timeout_s: Give up after this long, s (None: wait as long as the mission runs).
        show: Print the plan summary and a live progress line.
        mission_id: The id the submit reply gave the mission (None: not known).
        mission: The mission's name (checked when the ground station gives no ids).
        security: The client's certificate on the secure bus (None: the open bus).

    Raises:
        StackGoneError: No ground station answered for :data:`GONE_AFTER_S` (the exit comes
            at most ``GONE_AFTER_S + STATUS_QUERY_TIMEOUT_S + POLL_PERIOD_S`` = 4.5 s after
            its last answer).
        MissionGoneError: The ground station answers, but no longer about this mission.
        MissionClientError: The stack cannot be reached, or the timeout passed.
    """
    start = time.monotonic()
    printed_plan = False
    try:
        session = open_session(ZenohConfig.for_client(endpoint).secured(security))
    except Exception as exc:
        raise MissionClientError(f"cannot reach the stack at {endpoint}: {exc}") from None

    def end_line() -> None:
        if show:
            sys.stdout.write("\n")

    try:
        last_answer = time.monotonic()
        while True:
            status = _query_status(session, keys)
            now = time.monotonic()
            if status is None:
                if now - last_answer >= GONE_AFTER_S:
                    end_line()
                    raise StackGoneError(
                        f"the stack is gone: no ground station answered on {keys.mission} for "
                        f"{now - last_answer:.1f} s")
            else:
                last_answer = now
                reason = mission_gone_reason(status, mission_id, mission)
                if reason is not None:
                    end_line()
                    raise MissionGoneError(f"the mission {mission or mission_id!r} is gone: "
                                           f"{reason}")
                if show and not printed_plan and status.get("plan"):
                    print_plan_summary(status)
                    printed_plan = True
                if show:
                    sys.stdout.write("\r" + progress_line(status))
                    sys.stdout.flush()
                if status["phase"] in ("completed", "aborted", "failed"):
                    end_line()
                    return status
            if timeout_s is not None and now - start > timeout_s:
                end_line()
                raise MissionClientError(f"mission did not finish within {timeout_s:.0f} s")
            time.sleep(POLL_PERIOD_S)
    finally:
        session.close()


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
    if mission.is_fleet:
        return _plan_fleet_to_dir(mission, out_dir, leg_budget_s, seed, convergence_checks)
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


def _plan_fleet_to_dir(mission: Any, out_dir: Path, leg_budget_s: float, seed: int,
                       convergence_checks: int | None) -> int:
    """``canopy plan`` of a fleet mission: ``fleet.json`` (the summary), ``cf<k>/plan.json``
    per vehicle, and the top view of every vehicle's path."""
    from ground_station.fleet import FleetOptions, FleetPlanningError, fleet_to_json, plan_fleet
    from ground_station.plan import DEFAULT_CONVERGENCE_CHECKS, plan_to_json
    from ground_station.rrt import PlanningError

    checks = DEFAULT_CONVERGENCE_CHECKS if convergence_checks is None else (
        convergence_checks if convergence_checks > 0 else None)
    try:
        fleet = plan_fleet(mission, FleetOptions(leg_budget_s=leg_budget_s, seed=seed,
                                                 convergence_checks=checks))
    except (PlanningError, FleetPlanningError) as exc:
        print(f"canopy plan: {exc}", file=sys.stderr)
        return 1
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "fleet.json").write_text(json.dumps(fleet_to_json(fleet), indent=1))
    for v in fleet.vehicles:
        (out_dir / f"cf{v.vehicle}").mkdir(exist_ok=True)
        (out_dir / f"cf{v.vehicle}" / "plan.json").write_text(
            json.dumps(plan_to_json(v.plan), indent=1))
    from canopy.figures import plot_fleet_top_view

    plot_fleet_top_view(mission, fleet, out_dir / "plan_top_view.png")
    for v in fleet.vehicles:
        print(f"cf{v.vehicle}: targets {list(v.targets)}, {v.duration_s:.1f} s"
              + (f" (waits {v.wait_s:.2f} s)" if v.wait_s else ""))
    ratio = "" if fleet.makespan_ratio is None else (
        f", {fleet.makespan_ratio:.3f} x one vehicle ({fleet.baseline_makespan_s:.1f} s)")
    print(f"makespan {fleet.makespan_s:.1f} s{ratio}, min separation "
          f"{fleet.min_separation_m:.3f} m, planned in {fleet.planning_s:.1f} s")
    print(f"wrote {out_dir / 'fleet.json'}, cf1..cf{len(fleet.vehicles)}/plan.json and "
          f"{out_dir / 'plan_top_view.png'}")
    return 0
