"""The MAVSDK (native 4.x) flight scenario, run as a child process by test_mavlink_tools.py.

``python tests/system/_mavsdk_scenario.py PORT`` connects on ``udpin://127.0.0.1:PORT``,
arms, takes off to 1 m, turns to face north in offboard, flies to a point 1.5 m north of the
hover point with yaw 90°, measures how well it holds it, stops offboard, lands and waits
for the disarm. ``... PORT feed-forward`` instead flies each of MAVSDK's offboard setpoint
kinds in turn after the take-off (:func:`feed_forward`), ``... PORT circle`` flies whole laps
of a circle with ``set_position_velocity_ned`` (:func:`circle`). Each prints one JSON object (the
measurements and each step's outcome) as its last stdout line. Running MAVSDK in a child
keeps the C library's threads and sockets out of the pytest process and lets the test bound
the whole scenario with a timeout.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import AccelerationNed, Offboard, PositionNedYaw, VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode, Telemetry

HOLD_WINDOW_S = 2.0
SETTLE_TIMEOUT_S = 25.0


def _wait(predicate: Callable[[], bool], timeout_s: float, what: str) -> float:
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        if predicate():
            return time.monotonic() - start
        time.sleep(0.05)
    raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")


def _yaw_error_deg(yaw_deg: float, target_deg: float) -> float:
    return abs((yaw_deg - target_deg + 180.0) % 360.0 - 180.0)


def _snapshot(telemetry: Telemetry) -> list[float]:
    """(north, east, down) m and yaw deg as MAVSDK sees them now."""
    p = telemetry.position_velocity_ned().position
    return [round(p.north_m, 4), round(p.east_m, 4), round(p.down_m, 4),
            round(telemetry.attitude_euler().yaw_deg, 2)]


Step = Callable[[str], None]


def _take_off(mavsdk: Mavsdk, port: int, result: dict[str, object], step: Step,
              ) -> tuple[Action, Telemetry, Offboard, object]:
    """Connect, arm, take off to 1 m and wait for HOLD; the plugins and the hover position."""
    mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    t0 = time.monotonic()
    system = mavsdk.first_autopilot(timeout_s=15.0)
    if system is None:
        raise RuntimeError("no autopilot found")
    result["connect_s"] = round(time.monotonic() - t0, 2)
    result["autopilot"] = str(system.autopilot_type())
    step("first_autopilot")
    action, telemetry, offboard = Action(system), Telemetry(system), Offboard(system)
    _wait(lambda: telemetry.health().is_armable, 10.0, "is_armable")
    step("is_armable")
    action.arm()
    step("arm")
    action.set_takeoff_altitude(1.0)
    step("set_takeoff_altitude")
    action.takeoff()
    step("takeoff")
    _wait(lambda: telemetry.flight_mode() == FlightMode.TAKEOFF, 10.0, "mode TAKEOFF")
    _wait(lambda: telemetry.flight_mode() == FlightMode.HOLD, 30.0, "take-off to end in HOLD")
    hover = telemetry.position_velocity_ned().position
    result["hover_ned_m"] = [hover.north_m, hover.east_m, hover.down_m]
    step("hold after take-off")
    return action, telemetry, offboard, hover


def _run(port: int, fly: Callable[[Mavsdk, dict[str, object], Step], None]) -> dict[str, object]:
    """Run ``fly`` with a fresh MAVSDK; its outcome (or the error) as a dict."""
    result: dict[str, object] = {"steps": []}
    steps: list[str] = result["steps"]  # type: ignore[assignment]
    t_start = time.monotonic()

    def step(name: str) -> None:
        steps.append(f"{name} @{time.monotonic() - t_start:.2f}s")

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        fly(mavsdk, result, step)
        result["ok"] = True
    except Exception as exc:  # report what failed, as JSON, to the test
        result["ok"] = False
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        mavsdk.destroy()
    return result


def main(port: int) -> dict[str, object]:
    """Fly the scenario; return the measurements."""
    return _run(port, lambda mavsdk, result, step: _hold_scenario(mavsdk, port, result, step))


def _hold_scenario(mavsdk: Mavsdk, port: int, result: dict[str, object], step: Step) -> None:
    action, telemetry, offboard, hover = _take_off(mavsdk, port, result, step)
    # The vehicle starts facing east (NED yaw 90°): face north first, so that the
    # 90° of the target is a real turn.
    here = (hover.north_m, hover.east_m, hover.down_m)
    offboard.set_position_ned(PositionNedYaw(*here, 0.0))
    offboard.start()
    _wait(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 10.0, "mode OFFBOARD")
    step("offboard start")
    _wait(lambda: _yaw_error_deg(telemetry.attitude_euler().yaw_deg, 0.0) < 1.0, 15.0,
          "facing north")
    step("facing north")
    target = (hover.north_m + 1.5, hover.east_m, hover.down_m)
    offboard.set_position_ned(PositionNedYaw(*target, 90.0))

    result["at_offboard_start"] = _snapshot(telemetry)

    def errors() -> tuple[float, float]:
        p = telemetry.position_velocity_ned().position
        pos_err = math.dist((p.north_m, p.east_m, p.down_m), target)
        yaw_err = _yaw_error_deg(telemetry.attitude_euler().yaw_deg, 90.0)
        if not (math.isfinite(pos_err) and math.isfinite(yaw_err)):
            raise RuntimeError(f"non-finite telemetry: {_snapshot(telemetry)}")
        return pos_err, yaw_err

    result["settle_wall_s"] = round(
        _wait(lambda: errors()[0] < 0.03 and errors()[1] < 2.0, SETTLE_TIMEOUT_S,
              "the offboard target"), 2)
    worst_pos, worst_yaw = 0.0, 0.0
    end = time.monotonic() + HOLD_WINDOW_S
    samples = 0
    while time.monotonic() < end:
        pos_err, yaw_err = errors()
        worst_pos, worst_yaw = max(worst_pos, pos_err), max(worst_yaw, yaw_err)
        samples += 1
        time.sleep(0.02)
    result["at_hold_end"] = _snapshot(telemetry)
    result["hold_max_pos_err_m"] = worst_pos
    result["hold_max_yaw_err_deg"] = worst_yaw
    result["hold_samples"] = samples
    step("hold offboard target")
    offboard.stop()
    _wait(lambda: telemetry.flight_mode() == FlightMode.HOLD, 10.0, "HOLD after stop")
    step("offboard stop")
    action.land()
    step("land")
    result["land_wall_s"] = round(_wait(lambda: not telemetry.armed(), 40.0, "disarm"), 2)
    step("disarmed")



TRACK_S = 2.0
"""How long each moving setpoint is streamed, s (wall; the stack runs at --speed 1)."""


def _track(telemetry: Telemetry, send: Callable[[float], tuple[float, float, float]],
           seconds: float) -> tuple[float, list[float]]:
    """Stream ``send(t)`` (it sends the setpoint of time t and returns its NED position) at
    20 Hz for ``seconds``; the RMS distance from the setpoint's position (ignoring the first
    0.5 s) and the last position."""
    errors = []
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < seconds:
        target = send(t)
        p = telemetry.position_velocity_ned().position
        if t > 0.5:
            errors.append(math.dist((p.north_m, p.east_m, p.down_m), target))
        time.sleep(0.05)
    return math.sqrt(sum(e * e for e in errors) / max(len(errors), 1)), _snapshot(telemetry)


def _feed_forward_scenario(mavsdk: Mavsdk, port: int, result: dict[str, object],
                           step: Step) -> None:
    _, telemetry, offboard, hover = _take_off(mavsdk, port, result, step)
    yaw = 90.0  # it faces east: keep it
    n0, e0, d0 = hover.north_m, hover.east_m, hover.down_m

    # 1. set_position_ned: 0.5 m north
    offboard.set_position_ned(PositionNedYaw(n0, e0, d0, yaw))
    offboard.start()
    _wait(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 10.0, "mode OFFBOARD")
    step("offboard start")
    target = (n0 + 0.5, e0, d0)
    offboard.set_position_ned(PositionNedYaw(*target, yaw))

    def distance() -> float:
        p = telemetry.position_velocity_ned().position
        return math.dist((p.north_m, p.east_m, p.down_m), target)

    result["position_reach_s"] = round(_wait(lambda: distance() < 0.05, 15.0, "the point"), 2)
    step("set_position_ned")

    # 2. set_velocity_ned: 0.4 m/s east for TRACK_S
    start = _snapshot(telemetry)
    offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.4, 0.0, yaw))
    time.sleep(TRACK_S)
    v = telemetry.position_velocity_ned().velocity
    result["velocity_ned_m_s"] = [round(v.north_m_s, 3), round(v.east_m_s, 3),
                                  round(v.down_m_s, 3)]
    end = _snapshot(telemetry)
    result["velocity_moved_ned_m"] = [round(b - a, 3) for a, b in zip(start[:3], end[:3],
                                                                     strict=True)]
    step("set_velocity_ned")

    # 3. set_position_velocity_ned: a 0.3 m/s line north from where it is
    p = telemetry.position_velocity_ned().position
    n1, e1, d1 = p.north_m, p.east_m, p.down_m
    offboard.set_position_ned(PositionNedYaw(n1, e1, d1, yaw))
    time.sleep(1.0)

    def line(t: float) -> tuple[float, float, float]:
        pos = (n1 + 0.3 * t, e1, d1)
        offboard.set_position_velocity_ned(PositionNedYaw(*pos, yaw),
                                           VelocityNedYaw(0.3, 0.0, 0.0, yaw))
        return pos

    result["line_rms_m"], result["line_end"] = _track(telemetry, line, TRACK_S)
    result["line_end_target"] = list(line(TRACK_S))
    step("set_position_velocity_ned")

    # 4. set_position_velocity_acceleration_ned: a 0.4 m-radius circle at 0.4 m/s
    time.sleep(1.0)
    p = telemetry.position_velocity_ned().position
    cn, ce, cd = p.north_m - 0.4, p.east_m, p.down_m  # it starts on the circle
    r, w = 0.4, 1.0

    def circle(t: float) -> tuple[float, float, float]:
        c, s = math.cos(w * t), math.sin(w * t)
        pos = (cn + r * c, ce + r * s, cd)
        offboard.set_position_velocity_acceleration_ned(
            PositionNedYaw(*pos, yaw), VelocityNedYaw(-r * w * s, r * w * c, 0.0, yaw),
            AccelerationNed(-r * w * w * c, -r * w * w * s, 0.0))
        return pos

    result["circle_rms_m"], _ = _track(telemetry, circle, 2 * math.pi / w)
    step("set_position_velocity_acceleration_ned")
    offboard.stop()


CIRCLE_RADIUS_M = 0.75
CIRCLE_SPEED_M_S = 0.3
CIRCLE_LAPS = 2
"""The circle flown with ``set_position_velocity_ned`` by default (``... PORT circle [R V]``
overrides radius and speed): laps after the first are measured."""


def _circle_scenario(mavsdk: Mavsdk, port: int, result: dict[str, object], step: Step, *,
                     radius_m: float = CIRCLE_RADIUS_M,
                     speed_m_s: float = CIRCLE_SPEED_M_S) -> None:
    """A circle of ``radius_m`` at ``speed_m_s`` streamed with set_position_velocity_ned
    at 20 Hz of wall time; the RMS distance from the setpoint of each moment over the laps after
    the first, from MAVSDK's own telemetry (``telemetry_rmse_m``). The circle's wall-clock
    origin (``circle_t0_monotonic_s``, CLOCK_MONOTONIC, shared by every process on the host),
    centre and rate go into the result, so that the test can measure the truth against it."""
    _, telemetry, offboard, hover = _take_off(mavsdk, port, result, step)
    yaw = 90.0  # it faces east: keep it
    p = hover
    offboard.set_position_ned(PositionNedYaw(p.north_m, p.east_m, p.down_m, yaw))
    offboard.start()
    _wait(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 10.0, "mode OFFBOARD")
    step("offboard start")
    r, w = radius_m, speed_m_s / radius_m
    cn, ce, cd = p.north_m - r, p.east_m, p.down_m  # it starts on the circle, at angle 0
    lap_s = 2 * math.pi / w
    errors: list[float] = []
    t0 = time.monotonic()
    next_send = t0
    while (t := time.monotonic() - t0) < CIRCLE_LAPS * lap_s:
        c, s = math.cos(w * t), math.sin(w * t)
        target = (cn + r * c, ce + r * s, cd)
        offboard.set_position_velocity_ned(PositionNedYaw(*target, yaw),
                                           VelocityNedYaw(-r * w * s, r * w * c, 0.0, yaw))
        if t >= lap_s:
            q = telemetry.position_velocity_ned().position
            errors.append(math.dist((q.north_m, q.east_m, q.down_m), target))
        next_send += 0.05  # 20 Hz of wall time, without drift
        time.sleep(max(0.0, next_send - time.monotonic()))
    step("set_position_velocity_ned circle")
    result.update(circle_t0_monotonic_s=t0, circle_centre_ned_m=[cn, ce, cd],
                  circle_radius_m=r, circle_rate_rad_s=w, circle_lap_s=lap_s,
                  circle_laps=CIRCLE_LAPS, telemetry_samples=len(errors),
                  telemetry_rmse_m=math.sqrt(sum(e * e for e in errors) / max(len(errors), 1)))
    offboard.set_position_ned(PositionNedYaw(cn + r, ce, cd, yaw))
    offboard.stop()


def circle(port: int, radius_m: float = CIRCLE_RADIUS_M,
           speed_m_s: float = CIRCLE_SPEED_M_S) -> dict[str, object]:
    """Fly the set_position_velocity_ned circle; return the measurements."""
    return _run(port, lambda mavsdk, result, step: _circle_scenario(
        mavsdk, port, result, step, radius_m=radius_m, speed_m_s=speed_m_s))


def feed_forward(port: int) -> dict[str, object]:
    """Fly each MAVSDK offboard setpoint kind in turn; return the measurements."""
    return _run(port, lambda mavsdk, result, step: _feed_forward_scenario(
        mavsdk, port, result, step))


if __name__ == "__main__":
    port_arg = int(sys.argv[1])
    if sys.argv[2:3] == ["circle"]:
        extra = [float(x) for x in sys.argv[3:5]]
        print(json.dumps(circle(port_arg, *extra)), flush=True)
    else:
        scenario = feed_forward if sys.argv[2:] == ["feed-forward"] else main
        print(json.dumps(scenario(port_arg)), flush=True)
