"""A stock MAVSDK (native 4.x) mission script, run as a child process by test_mavlink_missions.py.

``python tests/system/_mavsdk_mission_scenario.py PORT`` connects on ``udpin://127.0.0.1:PORT``,
uploads 4 waypoints and a loiter (``mission`` plugin, positions around home), arms,
``start_mission``, follows ``mission_progress`` until ``is_mission_finished``, then
``return_to_launch`` and waits for the disarm on landing; finally ``download_mission``. Prints
one JSON object (what happened) as its last stdout line.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
from mavsdk.plugins.telemetry import Telemetry

EARTH_M = 6378137.0
LEGS_NE_M = ((1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0))
LOITER_NE_M, LOITER_S = (0.5, 0.5), 2.0
ALT_M = 1.0


def _wait(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")


def _item(lat0: float, lon0: float, north: float, east: float, loiter_s: float | None = None
          ) -> MissionItem:
    lat = lat0 + math.degrees(north / EARTH_M)
    lon = lon0 + math.degrees(east / (EARTH_M * math.cos(math.radians(lat0))))
    return MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=ALT_M,
                       is_fly_through=False, loiter_time_s=loiter_s, acceptance_radius_m=0.1)


def _summary(items: list[MissionItem]) -> list[list[float]]:
    return [[round(i.latitude_deg, 6), round(i.longitude_deg, 6),
             round(i.relative_altitude_m, 2),
             None if math.isnan(i.loiter_time_s) else round(i.loiter_time_s, 2)]
            for i in items]


def main(port: int) -> dict[str, object]:
    result: dict[str, object] = {"steps": []}
    steps: list[str] = result["steps"]  # type: ignore[assignment]
    t0 = time.monotonic()
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = mavsdk.first_autopilot(timeout_s=15.0)
        if system is None:
            raise RuntimeError("no autopilot found")
        action, telemetry, mission = Action(system), Telemetry(system), Mission(system)
        _wait(lambda: telemetry.health().is_armable and telemetry.health().is_home_position_ok,
              15.0, "armable with a home")
        home = telemetry.home()
        items = [_item(home.latitude_deg, home.longitude_deg, n, e) for n, e in LEGS_NE_M]
        items.append(_item(home.latitude_deg, home.longitude_deg, *LOITER_NE_M, LOITER_S))
        mission.set_return_to_launch_after_mission(False)
        mission.upload_mission(MissionPlan(items))
        result["uploaded"] = _summary(items)
        steps.append(f"upload @{time.monotonic() - t0:.1f}s")
        action.arm()
        mission.start_mission()
        steps.append(f"start_mission @{time.monotonic() - t0:.1f}s")
        progress: list[list[int]] = []
        result["progress"] = progress

        def finished() -> bool:
            p = mission.mission_progress()
            if not progress or progress[-1] != [p.current, p.total]:
                progress.append([p.current, p.total])
            return mission.is_mission_finished()

        _wait(finished, 150.0, "the mission to finish")
        p = mission.mission_progress()
        if progress[-1] != [p.current, p.total]:
            progress.append([p.current, p.total])
        result["finished"] = mission.is_mission_finished()
        steps.append(f"finished @{time.monotonic() - t0:.1f}s")
        action.return_to_launch()
        _wait(lambda: not telemetry.armed(), 90.0, "landed and disarmed")
        result["landed_disarmed"] = not telemetry.armed()
        steps.append(f"disarmed @{time.monotonic() - t0:.1f}s")
        result["downloaded"] = _summary(mission.download_mission().mission_items)
        result["ok"] = True
    except Exception as exc:  # report what failed, as JSON, to the test
        result["ok"] = False
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        mavsdk.destroy()
    return result


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]))), flush=True)
