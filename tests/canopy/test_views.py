"""The live views' pace and clock: wall-rate decimation on a simulated clock, sim-time stamps."""

from __future__ import annotations

import logging
import random

import pytest

from canopy.views import MAX_RATE_HZ, MalformedSamples, RateLimiter, Topics, sim_time_ns


class FakeClock:
    """A wall clock that the test advances."""

    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def _passed_at(arrivals_s: list[float], max_hz: float = MAX_RATE_HZ) -> list[float]:
    clock = FakeClock()
    limiter = RateLimiter(max_hz, clock)
    passed = []
    for t in arrivals_s:
        clock.now_s = t
        if limiter.allow():
            passed.append(t)
    return passed


def test_that_a_jittery_100_hz_stream_becomes_every_other_message() -> None:
    rng = random.Random(1)
    arrivals = [i * 0.01 + rng.uniform(-0.002, 0.002) for i in range(1, 1001)]

    passed = _passed_at(arrivals)

    assert passed == arrivals[::2]


@pytest.mark.parametrize("speed", [2.0, 10.0, 50.0])
def test_that_fast_streams_pass_at_most_the_rate_over_any_stretch(speed: float) -> None:
    arrivals = [i * 0.01 / speed for i in range(int(3000 * speed))]  # 30 s of wall time

    passed = _passed_at(arrivals)

    period = 1.0 / MAX_RATE_HZ
    for i, t in enumerate(passed):
        window = [u for u in passed[i:] if u < t + 1.0]  # one second from each message
        assert len(window) <= (1.0 + period / 4) * MAX_RATE_HZ + 1
    assert len(passed) >= 0.99 * 30 * MAX_RATE_HZ


def test_that_a_slow_stream_passes_whole() -> None:
    arrivals = [i * 0.05 for i in range(100)]  # 20 Hz

    assert _passed_at(arrivals) == arrivals


def test_that_a_rate_must_be_positive() -> None:
    with pytest.raises(ValueError, match="max_hz"):
        RateLimiter(0.0)


def test_that_malformed_samples_are_counted_and_logged_sparingly(
        caplog: pytest.LogCaptureFixture) -> None:
    counter = MalformedSamples(logging.getLogger("t"), "vehicle state")
    with caplog.at_level(logging.WARNING, logger="t"):
        for _ in range(120):
            counter.record("canopy/cf1/vehicle/state", ValueError("bad"))

    assert counter.count == 120
    assert len(caplog.records) == 3  # the 1st, 10th and 100th


def test_that_sim_time_is_integer_nanoseconds_and_topics_are_per_vehicle() -> None:
    assert sim_time_ns(0.07) == 70_000_000
    assert sim_time_ns(12.34) == 12_340_000_000
    with pytest.raises(ValueError, match="sim time"):
        sim_time_ns(-0.01)
    with pytest.raises(ValueError, match="sim time"):
        sim_time_ns(float("nan"))
    topics = Topics.for_vehicle("cf2")
    assert (topics.pose, topics.odom, topics.tf) == ("/cf2/pose", "/cf2/odom", "/tf")
