"""What the outside views of a flight share: their names, their clock and their pace.

Three views show a flight to outside tools: the MCAP export of a log
(:mod:`canopy.export_mcap`), the live Foxglove server (:mod:`canopy.foxglove_bridge`) and the
live ROS 2 view (:mod:`canopy.ros2_bridge`). They name topics and frames from one table, so
that a layout, a bag and a live session agree:

- frames: ``world`` is the world ENU frame (x east, y north, z up, m); ``<vid>/base_link`` the
  body FLU frame of vehicle ``<vid>`` (x forward, y left, z up);
- clock: every stamp is sim time (the ``t_sim_s`` of the sample, ``step_id`` × 10 ms) in
  integer nanoseconds, never wall time;
- pace (the live views only): each topic of each vehicle is decimated to at most
  :data:`MAX_RATE_HZ` of wall time (:class:`RateLimiter`), so a fast speed factor does not
  flood a viewer. A :class:`LatestSample` subscriber keeps only the newest sample of its key
  (Zenoh drops the older ones before Python sees them) and hands it out when its limiter
  allows, so decimation costs nothing per dropped sample. A sample that does not decode is
  counted and logged (:class:`MalformedSamples`), never fatal.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import zenoh

from protocol.keys import DEFAULT_VEHICLE_ID

WORLD_FRAME = "world"
"""Frame id of the world (ENU)."""

NS_PER_S = 1_000_000_000

MAX_RATE_HZ = 50.0
"""The most messages per second of wall time a live view sends on one topic of one vehicle."""


def vehicle_frame(vehicle_id: str) -> str:
    """Frame id of the vehicle's body (FLU): ``<vid>/base_link``."""
    return f"{vehicle_id}/base_link"


def sim_time_ns(t_sim_s: float) -> int:
    """Sim time, s → integer nanoseconds (rounded, so 0.07 s is 70 000 000 ns exactly).

    Raises:
        ValueError: ``t_sim_s`` is negative or not finite.
    """
    if not math.isfinite(t_sim_s) or t_sim_s < 0.0:
        raise ValueError(f"sim time must be finite and >= 0, got {t_sim_s!r}")
    return round(t_sim_s * NS_PER_S)


@dataclass(frozen=True, slots=True)
class Topics:
    """The topics of one vehicle (each view publishes the subset it has; see its module)."""

    tf: str
    pose: str
    odom: str
    reference: str
    motors: str
    errors: str
    forest: str
    events: str

    @classmethod
    def for_vehicle(cls, vehicle_id: str = DEFAULT_VEHICLE_ID) -> Topics:
        """The topics for vehicle ``vehicle_id``."""
        v = f"/{vehicle_id}"
        return cls(tf="/tf", pose=f"{v}/pose", odom=f"{v}/odom", reference=f"{v}/reference",
                   motors=f"{v}/motors", errors=f"{v}/errors", forest="/forest",
                   events="/events")


class RateLimiter:
    """Decimation of one stream to at most ``max_hz`` messages per second of wall time.

    A virtual-schedule limiter (GCRA): a message passes when the wall clock has reached its
    slot minus a tolerance of a quarter period, and the next slot is one period after the
    later of the slot and the message. So over any stretch of wall time T at most
    ``(T + period/4)·max_hz + 1`` messages pass (in the long run, ``max_hz`` per second), and
    a 100 Hz stream with jitter becomes an even 50 Hz (every other message) rather than an
    uneven one.

    Args:
        max_hz: The largest rate, messages per second of wall time (> 0).
        clock: Wall clock, s (monotonic); injectable for tests.
    """

    def __init__(self, max_hz: float = MAX_RATE_HZ,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not max_hz > 0.0:
            raise ValueError(f"max_hz must be > 0, got {max_hz!r}")
        self.period_s = 1.0 / max_hz
        self._tolerance_s = 0.25 * self.period_s
        self._clock = clock
        self._slot_s: float | None = None
        self.passed = 0
        self.dropped = 0

    @property
    def due_s(self) -> float:
        """The earliest wall time (clock's) at which the next message passes."""
        return -math.inf if self._slot_s is None else self._slot_s - self._tolerance_s

    def allow(self) -> bool:
        """Whether a message arriving now passes (and, if so, take its slot)."""
        now = self._clock()
        if now < self.due_s:
            self.dropped += 1
            return False
        self._slot_s = max(now, self._slot_s if self._slot_s is not None else now) \
            + self.period_s
        self.passed += 1
        return True


class LatestSample:
    """The newest sample of one key expression, handed out at most ``max_hz`` of wall time.

    Args:
        session: The Zenoh session.
        key: The key expression to subscribe to.
        max_hz: The most samples :meth:`take` returns per second of wall time.
        clock: Wall clock, s (monotonic); injectable for tests.
    """

    def __init__(self, session: zenoh.Session, key: str, max_hz: float = MAX_RATE_HZ,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.key = key
        self.limiter = RateLimiter(max_hz, clock)
        self._clock = clock
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(1))

    def take(self) -> bytes | None:
        """The newest sample's payload if one arrived and the limiter allows it, else None."""
        if self._clock() < self.limiter.due_s:
            return None
        sample = self._sub.try_recv()
        if sample is None or not self.limiter.allow():
            return None
        return sample.payload.to_bytes()

    def close(self) -> None:
        """Undeclare the subscriber."""
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            logging.getLogger(__name__).debug("undeclare failed for %s", self.key,
                                              exc_info=True)


POLL_MIN_S = 0.002
"""The shortest pause of a live view's loop between looks at its subscribers, s."""
POLL_MAX_S = 0.02
"""The longest pause, s (the latency of a sample that arrives after its slot opened)."""


def pause(streams: Sequence[LatestSample], stop: threading.Event,
          clock: Callable[[], float] = time.monotonic) -> None:
    """Wait until the earliest stream may pass a sample again (clamped to the poll bounds)."""
    due = min((s.limiter.due_s for s in streams), default=math.inf)
    stop.wait(min(max(due - clock(), POLL_MIN_S), POLL_MAX_S))


class MalformedSamples:
    """Counts samples that did not decode, and logs the 1st, 10th, 100th… of them.

    Args:
        logger: Where the warnings go.
        what: What is counted, for the log line (e.g. ``"vehicle state"``).
    """

    def __init__(self, logger: logging.Logger, what: str) -> None:
        self._logger = logger
        self._what = what
        self.count = 0

    def record(self, key: str, error: Exception) -> None:
        """Count one malformed sample on ``key``."""
        self.count += 1
        if math.log10(self.count).is_integer():
            self._logger.warning("skipped a malformed %s on %s (%d so far): %s", self._what,
                                 key, self.count, error)
        else:
            self._logger.debug("skipped a malformed %s on %s: %s", self._what, key, error)
