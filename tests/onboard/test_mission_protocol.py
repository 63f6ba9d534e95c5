"""The mission protocol's pure core (upload, download, clear, re-requests, refusals) and the
vehicle's own flight of a mission (steps → jerk-limited reference), with hand-made times."""

from __future__ import annotations

import itertools
import math

import pytest

from onboard.mavlink.mission import (
    Committed,
    MissionItem,
    MissionServer,
    SendAck,
    SendCount,
    SendItem,
    SendRequest,
    item_refusal,
    step_of,
)
from onboard.mission import Action, MissionLimits, MissionRunner, MissionStep, StepKind
from protocol.geodetic import GeodeticOrigin, geodetic
from protocol.px4 import MavCmd, MissionResult

GCS = (255, 190)
OTHER = (42, 1)
ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
REL = 6  # MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def wp(seq: int, east: float = 0.0, north: float = 0.0, alt: float = 1.0, *,
       command: int = MavCmd.NAV_WAYPOINT, frame: int = REL, p: tuple = (0.0, 0.0, 0.0, math.nan),
       ) -> MissionItem:
    lat, lon, _ = geodetic((east, north, 0.0), ORIGIN)
    return MissionItem(seq, frame, command, 0, 1, *p, lat, lon, alt)


def test_that_an_upload_requests_each_item_in_turn_and_acks_then_commits() -> None:
    sut = MissionServer()
    assert sut.on_count(GCS, 3, 0, 0.0) == [SendRequest(GCS, 0, 0)]
    assert sut.on_item(GCS, wp(0), 0.1) == [SendRequest(GCS, 1, 0)]
    assert sut.on_item(GCS, wp(1, 1.0), 0.2) == [SendRequest(GCS, 2, 0)]
    replies = sut.on_item(GCS, wp(2, 2.0), 0.3)
    assert replies[0] == SendAck(GCS, MissionResult.ACCEPTED, 0)
    assert isinstance(replies[1], Committed) and len(replies[1].items) == 3
    assert not sut.uploading and len(sut.items) == 3


def test_that_an_overdue_item_is_re_requested_then_the_upload_is_cancelled() -> None:
    sut = MissionServer()
    sut.on_count(GCS, 2, 0, 0.0)
    sut.on_item(GCS, wp(0), 0.1)
    assert sut.poll(0.2) == []  # not yet overdue
    t = 0.1
    for _ in range(sut.config.max_retries):
        t += sut.config.retry_timeout_s
        assert sut.poll(t) == [SendRequest(GCS, 1, 0)]
    t += sut.config.retry_timeout_s
    assert sut.poll(t) == [SendAck(GCS, MissionResult.OPERATION_CANCELLED, 0)]
    assert not sut.uploading and sut.items == ()  # the old (empty) mission kept
    assert sut.retransmissions == sut.config.max_retries


def test_that_out_of_sequence_items_are_re_requested_and_duplicates_ignored() -> None:
    sut = MissionServer()
    sut.on_count(GCS, 3, 0, 0.0)
    sut.on_item(GCS, wp(0), 0.1)
    assert sut.on_item(GCS, wp(2), 0.2) == [SendRequest(GCS, 1, 0)]
    assert sut.on_item(GCS, wp(0), 0.2) == []
    assert sut.on_item(GCS, wp(1), 0.3) == [SendRequest(GCS, 2, 0)]


@pytest.mark.parametrize(("item", "result"), [
    (wp(0, command=31000), MissionResult.UNSUPPORTED),  # MAV_CMD_WAYPOINT_USER_1
    (wp(0, command=MavCmd.DO_SET_MODE), MissionResult.UNSUPPORTED),
    (wp(0, frame=1), MissionResult.UNSUPPORTED_FRAME),  # LOCAL_NED
    (wp(0, alt=math.nan), MissionResult.INVALID_PARAM7),
    (wp(0, p=(-1.0, 0.0, 0.0, 0.0)), MissionResult.INVALID_PARAM1),
    (MissionItem(0, REL, MavCmd.NAV_WAYPOINT, 0, 1, 0, 0, 0, 0, 95 * 10**7, 0, 1.0),
     MissionResult.INVALID_PARAM5_X),
])
def test_that_items_the_vehicle_cannot_fly_are_refused_with_the_right_result(
        item: MissionItem, result: MissionResult) -> None:
    assert item_refusal(item) == result
    sut = MissionServer()
    sut.on_count(GCS, 2, 0, 0.0)
    sut.on_item(GCS, wp(0), 0.0)
    sut.on_count(GCS, 1, 0, 0.1)  # the same GCS restarts
    assert sut.on_item(GCS, item, 0.2) == [SendAck(GCS, result, 0)]
    assert sut.items == () and sut.refused == 1


def test_that_download_clear_and_other_plans_follow_the_protocol() -> None:
    sut = MissionServer()
    sut.on_count(GCS, 1, 0, 0.0)
    sut.on_item(GCS, wp(0, 1.0, 2.0), 0.0)
    assert sut.on_request_list(GCS, 0) == [SendCount(GCS, 1, 0)]
    assert sut.on_request(GCS, 0, 0, current_seq=0) == [SendItem(GCS, sut.items[0].__class__(
        **{**{f: getattr(sut.items[0], f) for f in sut.items[0].__slots__}, "current": 1}))]
    assert sut.on_request(GCS, 1, 0) == [SendAck(GCS, MissionResult.INVALID_SEQUENCE, 0)]
    assert sut.on_request_list(GCS, 1) == [SendCount(GCS, 0, 1)]  # no fence
    assert sut.on_count(GCS, 2, 2, 0.0) == [SendAck(GCS, MissionResult.UNSUPPORTED, 2)]
    assert sut.on_clear(GCS, 0, busy="mission in progress")[0].result == MissionResult.DENIED
    assert sut.on_clear(GCS, 0) == [SendAck(GCS, MissionResult.ACCEPTED, 0), Committed(())]
    assert sut.on_request_list(GCS, 0) == [SendCount(GCS, 0, 0)]


def test_that_a_second_ground_station_is_denied_during_an_upload() -> None:
    sut = MissionServer()
    sut.on_count(GCS, 2, 0, 0.0)
    assert sut.on_count(OTHER, 1, 0, 0.1) == [SendAck(OTHER, MissionResult.DENIED, 0)]
    assert sut.on_item(OTHER, wp(0), 0.1) == []
    assert sut.on_item(GCS, wp(0), 0.1) == [SendRequest(GCS, 1, 0)]


def test_that_items_become_world_steps_about_the_fixed_origin() -> None:
    step = step_of(wp(3, 1.5, -2.0, 1.2, p=(2.0, 0.3, 0.0, 0.0)), ORIGIN)
    assert step.kind == StepKind.WAYPOINT and step.seq == 3
    assert step.xy == pytest.approx((1.5, -2.0), abs=0.01)  # degE7 ≈ 1 cm
    assert (step.z, step.z_relative, step.hold_s, step.acceptance_m) == (1.2, True, 2.0, 0.3)
    assert step.yaw_enu_rad == pytest.approx(math.pi / 2)  # NED 0° (north) is ENU 90°
    assert step_of(wp(0, command=MavCmd.NAV_LAND, p=(0, 0, 0, math.nan)), ORIGIN).kind \
        == StepKind.LAND
    here = MissionItem(0, REL, MavCmd.NAV_LOITER_TIME, 0, 1, 5.0, 0, 0, 0, 0, 0, 1.0)
    assert step_of(here, ORIGIN).xy is None
    amsl = step_of(wp(0, alt=489.0, frame=5), ORIGIN)
    assert (amsl.z, amsl.z_relative) == (pytest.approx(1.0), False)


# ----------------------------------------------------------------------------- the runner


def fly(runner: MissionRunner, t_end: float, dt: float = 0.01, lag: float = 0.0):
    """Step a perfect tracker (the vehicle sits on the reference); the refs and events."""
    t, here = runner._t_s, runner._pos
    refs, reached, actions = [], [], []
    while t < t_end and not runner.finished:
        t += dt
        out = runner.update(here, t)
        here = out.reference.pos_world_m
        refs.append((t, out.reference))
        reached += out.reached
        if out.action is not None:
            actions.append(out.action)
    return refs, reached, actions


def test_that_a_mission_is_flown_leg_by_leg_within_the_speed_and_acceleration_limits() -> None:
    steps = (
        MissionStep(0, StepKind.TAKEOFF, z=1.0),
        MissionStep(1, StepKind.SPEED, speed_m_s=0.8),
        MissionStep(2, StepKind.WAYPOINT, (2.0, 0.0), 1.0),
        MissionStep(3, StepKind.LOITER, (2.0, 1.0), 1.5, yaw_enu_rad=None, hold_s=1.0),
        MissionStep(4, StepKind.YAW, yaw_enu_rad=math.pi / 2, yaw_relative=True),
        MissionStep(5, StepKind.LAND),
    )
    lim = MissionLimits()
    sut = MissionRunner(steps, 0, home=(0.0, 0.0, 0.0125), start_pos=(0.0, 0.0, 0.0125),
                        start_yaw_rad=0.0, t_s=0.0, limits=lim)
    refs, reached, actions = fly(sut, 60.0)
    assert reached == [0, 1, 2, 3, 4, 5] and actions == [Action.LAND]
    speeds = [math.dist((0, 0, 0), r.vel_world_m_s) for _, r in refs]
    accels = [math.dist((0, 0, 0), r.acc_world_m_s2) for _, r in refs]
    assert max(speeds) <= 0.8 + 1e-9 and max(speeds) > 0.7
    assert max(accels) <= lim.accel_m_s2 + 1e-9
    steps_between = [math.dist(a.pos_world_m, b.pos_world_m) for (_, a), (_, b)
                     in itertools.pairwise(refs)]
    assert max(steps_between) < 0.8 * 0.01 + 1e-6  # continuous: no jump between legs
    last = refs[-1][1]
    assert last.pos_world_m == pytest.approx((2.0, 1.0, 1.5125))  # 1.5 m above home
    # the 0.5 m climb leg to the loiter point faced nowhere new; the relative turn: +90°
    assert last.yaw_enu_rad == pytest.approx(math.pi / 2, abs=1e-6)


def test_that_a_waypoint_is_reached_only_within_its_acceptance_radius_and_after_its_hold() -> None:
    steps = (MissionStep(0, StepKind.WAYPOINT, (1.0, 0.0), 0.0, False, hold_s=2.0,
                         acceptance_m=0.05),)
    sut = MissionRunner(steps, 0, home=(0.0, 0.0, 0.0), start_pos=(0.0, 0.0, 0.0),
                        start_yaw_rad=0.0, t_s=0.0)
    sut.update((0.0, 0.0, 0.0), 0.01)  # the leg starts
    out = sut.update((0.0, 0.0, 0.0), 100.0)  # the profile is over, the vehicle is not there
    assert out.reached == () and out.reference.pos_world_m == pytest.approx((1.0, 0.0, 0.0))
    assert sut.update((0.97, 0.0, 0.0), 100.1).reached == ()  # arrived: the hold starts
    assert sut.update((0.97, 0.0, 0.0), 102.0).reached == ()
    assert sut.update((0.97, 0.0, 0.0), 102.2).reached == (0,)
    assert sut.finished and sut.current_seq == 1


def test_that_from_the_ground_the_runner_climbs_first_and_faces_along_long_legs() -> None:
    steps = (MissionStep(0, StepKind.WAYPOINT, (0.0, 2.0), 1.0), MissionStep(1, StepKind.RTL))
    sut = MissionRunner(steps, 0, home=(0.0, 0.0, 0.0), start_pos=(0.0, 0.0, 0.0),
                        start_yaw_rad=0.0, t_s=0.0, takeoff_z=1.0)
    refs, reached, actions = fly(sut, 60.0)
    climb = [r for _, r in refs if r.pos_world_m[1] < 1e-9]
    assert max(r.pos_world_m[2] for r in climb) == pytest.approx(1.0)  # vertical first
    assert reached == [0, 1] and actions == [Action.RTL]
    assert refs[-1][1].yaw_enu_rad == pytest.approx(math.pi / 2)  # faced north, along the leg
