"""Fleet numbering: vehicle ids, MAVLink system ids, UDP ports and default start poses.

A fleet of ``n`` vehicles (``canopy up --vehicles N``) numbers its vehicles ``k = 1 … n``
the way PX4 multi-vehicle SITL numbers its instances (instance ``k − 1``):

- vehicle id ``cf<k>``, MAVLink system id ``k``;
- API/offboard link (MAVSDK) to UDP ``api_base + k − 1`` (default 14540 + k − 1);
- GCS link to UDP ``gcs_port`` (default 14550), the same for all, told apart by system id.

Start poses are ``(x_m, y_m, yaw_deg)`` in world ENU, each vehicle resting on the ground
(the shape of the single-vehicle ``--spawn``); :func:`default_row` puts ``n`` of them side
by side. Every module that numbers a fleet asks here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

MAX_VEHICLES = 64
"""Largest fleet: MAVLink system ids stay well below 245 (the GCS and tools' ids)."""

API_PORT_BASE = 14540
"""UDP port of vehicle 1's API/offboard link (MAVSDK's default); vehicle k: base + k − 1."""

GCS_PORT = 14550
"""UDP port every vehicle's GCS link goes to (QGroundControl, MAVProxy)."""

ROW_SPACING_M = 1.0
"""Distance between neighbours of the default start row, m (twice the 0.5 m separation)."""

StartPose = tuple[float, float, float]
"""``(x_m, y_m, yaw_deg)``: where a vehicle starts, resting on the ground, world ENU."""


def check_fleet_size(n: int) -> int:
    """``n`` if it is a valid fleet size (1 … :data:`MAX_VEHICLES`), else ValueError."""
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_VEHICLES:
        raise ValueError(f"vehicles must be an integer in 1..{MAX_VEHICLES}, got {n!r}")
    return n


def fleet_vehicle_id(k: int) -> str:
    """The vehicle id of vehicle ``k`` (1-based): ``cf<k>``."""
    if not 1 <= k <= MAX_VEHICLES:
        raise ValueError(f"vehicle number must be in 1..{MAX_VEHICLES}, got {k}")
    return f"cf{k}"


def fleet_vehicle_ids(n: int) -> tuple[str, ...]:
    """The vehicle ids of a fleet of ``n``: ``cf1`` … ``cf<n>``."""
    return tuple(fleet_vehicle_id(k) for k in range(1, check_fleet_size(n) + 1))


def system_id(k: int) -> int:
    """MAVLink system id of vehicle ``k`` (1-based): ``k``."""
    fleet_vehicle_id(k)  # validates k
    return k


def api_port(k: int, base: int = API_PORT_BASE) -> int:
    """UDP port of vehicle ``k``'s API/offboard link: ``base + k − 1``."""
    fleet_vehicle_id(k)
    port = base + k - 1
    if not 0 < port < 65536:
        raise ValueError(f"API port {port} of vehicle {k} (base {base}) is not in 1..65535")
    return port


def default_row(n: int, first: StartPose = (0.0, 0.0, 0.0),
                spacing_m: float = ROW_SPACING_M) -> tuple[StartPose, ...]:
    """``n`` start poses side by side: vehicle 1 at ``first``, each next one ``spacing_m``
    further along the vehicles' right-hand side (−y of the body when yaw is 0: south), all
    with the same yaw."""
    check_fleet_size(n)
    x0, y0, yaw_deg = first
    yaw = math.radians(yaw_deg)
    # The right of a body facing yaw: (sin yaw, −cos yaw) in ENU.
    dx, dy = math.sin(yaw) * spacing_m, -math.cos(yaw) * spacing_m
    return tuple((x0 + i * dx, y0 + i * dy, yaw_deg) for i in range(n))


def check_starts(starts: Sequence[Sequence[float]], n: int) -> tuple[StartPose, ...]:
    """Validate ``n`` start poses ``(x_m, y_m, yaw_deg)``: finite, one per vehicle, and no
    two closer than the 0.1 m where two airframes would overlap at rest.

    Raises:
        ValueError: naming the vehicle and what is wrong.
    """
    check_fleet_size(n)
    if len(starts) != n:
        raise ValueError(f"{len(starts)} start poses given for {n} vehicles (one each)")
    out: list[StartPose] = []
    for k, pose in enumerate(starts, start=1):
        if len(pose) != 3:
            raise ValueError(f"start pose of cf{k} must be (x_m, y_m, yaw_deg), got {pose!r}")
        x, y, yaw = (float(v) for v in pose)
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise ValueError(f"start pose of cf{k} must be finite, got {pose!r}")
        out.append((x, y, yaw))
    for i, a in enumerate(out):
        for j in range(i + 1, len(out)):
            if math.dist(a[:2], out[j][:2]) < MIN_START_DISTANCE_M:
                raise ValueError(f"start poses of cf{i + 1} and cf{j + 1} are "
                                 f"{math.dist(a[:2], out[j][:2]):.3f} m apart (at least "
                                 f"{MIN_START_DISTANCE_M} m: the airframes would overlap)")
    return tuple(out)


MIN_START_DISTANCE_M = 0.15
"""Closest two start poses may be, m (the Crazyflie is about 0.1 m across, rotor tips)."""
