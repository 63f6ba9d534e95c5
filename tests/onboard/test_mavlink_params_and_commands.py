"""The one parameter table and the command dispatch table of onboard/mavlink."""

from __future__ import annotations

import math

import pytest

from onboard.autopilot import Autopilot, AutopilotConfig, Mode
from onboard.controllers.pid import CascadedPidController
from onboard.failsafe import Geofence, Severity
from onboard.mavlink.commands import COMMAND_HANDLERS, CommandArgs, execute
from onboard.mavlink.params import ParamTable
from protocol.px4 import MavCmd, MavResult
from protocol.setpoints import OFFBOARD_TRUST_RADIUS_M


def _table() -> tuple[ParamTable, CascadedPidController, CascadedPidController]:
    a, b = CascadedPidController(), CascadedPidController()
    return ParamTable(Autopilot(a, b, config=AutopilotConfig()), [a, b]), a, b


def test_that_every_parameter_reads_back_what_was_written() -> None:
    table, _, _ = _table()
    for name, value in table.values().items():
        new = value + 0.25 if not name.endswith("_MIN") else value - 0.25
        table.set(name, new)
        assert table.get(name) == pytest.approx(new), name
        assert table.values()[name] == pytest.approx(new), name


def test_that_the_table_holds_gains_then_autopilot_settings_in_order() -> None:
    table, _, _ = _table()
    autopilot_part = ["MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "COM_DL_LOSS_T", "COM_FAIL_ACT_T",
                      "OFB_TRUST_RAD", "GF_NORTH_MIN", "GF_NORTH_MAX", "GF_EAST_MIN",
                      "GF_EAST_MAX", "GF_DOWN_MIN", "GF_DOWN_MAX"]
    assert table.names[-len(autopilot_part):] == autopilot_part
    assert all(n.startswith("CP_") for n in table.names[:-len(autopilot_part)])
    assert table.get("OFB_TRUST_RAD") == OFFBOARD_TRUST_RADIUS_M
    assert ParamTable(table.autopilot).names == autopilot_part  # no controller: no gains


def test_that_writes_reach_the_config_in_its_own_frame_and_every_controller() -> None:
    table, a, b = _table()
    table.set("COM_OF_LOSS_T", 2.0)
    assert table.autopilot.config.offboard_loss_timeout_s == 2.0
    table.set("GF_DOWN_MIN", -4.0)  # 4 m up
    assert table.autopilot.config.geofence.max_world_m[2] == 4.0
    table.set("GF_NORTH_MAX", 7.0)  # north is ENU y
    assert table.autopilot.config.geofence.max_world_m[1] == 7.0
    gain = table.names[0]
    table.set(gain, 0.5)
    assert a.gains.to_params()[gain] == b.gains.to_params()[gain] == 0.5


@pytest.mark.parametrize(("name", "value"), [
    ("COM_DL_LOSS_T", -1.0),  # below the range
    ("MIS_TAKEOFF_ALT", 0.0),  # refused by AutopilotConfig (> 0)
    ("GF_EAST_MIN", 20.0),  # min above max
    ("OFB_TRUST_RAD", math.nan),
])
def test_that_values_out_of_range_are_refused_and_change_nothing(name: str, value: float) -> None:
    table, _, _ = _table()
    before = table.values()
    with pytest.raises(ValueError):
        table.set(name, value)
    assert table.values() == before


def test_that_an_unknown_parameter_is_a_key_error() -> None:
    table, _, _ = _table()
    with pytest.raises(KeyError):
        table.set("NOPE", 1.0)


class FakeHost:
    """A CommandHost without MAVLink: records texts and replies."""

    def __init__(self) -> None:
        self.autopilot = Autopilot(CascadedPidController(), config=AutopilotConfig(
            geofence=Geofence()))
        self.t_sim_s = 0.0
        self.home_amsl_m = 488.0
        self.texts: list[str] = []
        self.intervals: dict[int, float] = {}

    def can_build(self, msg_id: int) -> bool:
        return msg_id in (148, 242, 0)

    def build(self, msg_id: int) -> object | None:
        return None if msg_id == 242 else f"msg {msg_id}"

    def message_interval(self, msg_id: int) -> object:
        return f"interval {msg_id}"

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        self.intervals[msg_id] = interval_us
        return msg_id == 0

    def emit(self, msg: object | None, out: list) -> None:
        if msg is not None:
            out.append(msg)

    def own_text(self, severity: Severity, text: str, t_wall_s: float, out: list) -> None:
        self.texts.append(text)


def _run(host: FakeHost, command: int, *p: float) -> tuple[int, list]:
    out: list = []
    params = (tuple(p) + (0.0,) * 7)[:7]
    return execute(host, command, CommandArgs(params, None, 0.0), out), out


def test_that_every_project_command_has_a_handler_and_others_are_unsupported() -> None:
    mission_items_only = {MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME, MavCmd.NAV_DELAY,
                          MavCmd.DO_CHANGE_SPEED, MavCmd.CONDITION_YAW}
    assert set(COMMAND_HANDLERS) == set(MavCmd) - mission_items_only
    host = FakeHost()
    for command in (0, 16, 183, 246, 519, 2500, 65535):
        assert command not in COMMAND_HANDLERS
        assert _run(host, command) == (MavResult.UNSUPPORTED, [])


def test_that_every_handler_answers_a_mav_result() -> None:
    host = FakeHost()
    for command in COMMAND_HANDLERS:
        result, _ = _run(host, command, math.nan, math.nan, math.nan, math.nan, math.nan,
                         math.nan, math.nan)
        assert result in set(MavResult), command


def test_that_the_handlers_do_their_job() -> None:
    host = FakeHost()
    assert _run(host, MavCmd.COMPONENT_ARM_DISARM, 2.0)[0] == MavResult.DENIED
    assert host.texts[-1].startswith("arm/disarm: bad param1")
    assert _run(host, MavCmd.DO_SET_MODE, 1, 4, 4)[0] == MavResult.DENIED  # AUTO.MISSION
    assert _run(host, MavCmd.MISSION_START)[0] == MavResult.DENIED
    assert _run(host, MavCmd.REQUEST_MESSAGE, 148) == (MavResult.ACCEPTED, ["msg 148"])
    assert _run(host, MavCmd.REQUEST_MESSAGE, 33) == (MavResult.DENIED, [])
    assert _run(host, MavCmd.GET_HOME_POSITION) == (MavResult.TEMPORARILY_REJECTED, [])
    assert _run(host, MavCmd.REQUEST_AUTOPILOT_CAPABILITIES) == (MavResult.ACCEPTED, ["msg 148"])
    assert _run(host, MavCmd.GET_MESSAGE_INTERVAL, 0) == (MavResult.ACCEPTED, ["interval 0"])
    assert _run(host, MavCmd.SET_MESSAGE_INTERVAL, 0, 1e6)[0] == MavResult.ACCEPTED
    assert _run(host, MavCmd.NAV_LAND)[0] == MavResult.DENIED  # disarmed
    assert host.autopilot.mode == Mode.STANDBY


def test_that_rl_int_en_switches_the_rl_integrator_and_refuses_other_values() -> None:
    from onboard.autopilot import Autopilot
    from onboard.controllers.pid import CascadedPidController
    from onboard.mavlink.params import ParamTable
    from onboard.policy import RlController

    rl = RlController()
    sut = ParamTable(Autopilot(rl, CascadedPidController()))
    assert sut.get("RL_INT_EN") == 1.0 and rl.integrator_enabled  # on by default
    sut.set("RL_INT_EN", 0.0)
    assert not rl.integrator_enabled and sut.get("RL_INT_EN") == 0.0
    with pytest.raises(ValueError, match="0 or 1"):
        sut.set("RL_INT_EN", 0.5)
    assert not rl.integrator_enabled
    assert "RL_INT_EN" not in ParamTable(Autopilot(CascadedPidController(), None)).names


def test_that_rl_dob_en_switches_the_rl_disturbance_feed_forward_and_refuses_other_values(
        ) -> None:
    from onboard.autopilot import Autopilot
    from onboard.controllers.pid import CascadedPidController
    from onboard.mavlink.params import ParamTable
    from onboard.policy import RlController

    rl = RlController()
    sut = ParamTable(Autopilot(rl, CascadedPidController()))
    assert sut.get("RL_DOB_EN") == 1.0 and rl.disturbance_observer_enabled  # on by default
    rl.disturbance.estimate_m_s2 = (0.1, 0.2)
    sut.set("RL_DOB_EN", 0.0)
    assert not rl.disturbance_observer_enabled and sut.get("RL_DOB_EN") == 0.0
    assert rl.disturbance.estimate_m_s2 == (0.0, 0.0)  # cleared
    with pytest.raises(ValueError, match="RL_DOB_EN must be 0 or 1"):
        sut.set("RL_DOB_EN", 0.5)
    assert not rl.disturbance_observer_enabled
    sut.set("RL_DOB_EN", 1.0)
    assert rl.disturbance_observer_enabled and rl.integrator_enabled  # the two are apart
    assert "RL_DOB_EN" not in ParamTable(Autopilot(CascadedPidController(), None)).names


def test_that_rl_pos_err_max_sets_the_rl_error_limit_and_refuses_what_is_out_of_range() -> None:
    from onboard.autopilot import Autopilot
    from onboard.controllers.pid import CascadedPidController
    from onboard.mavlink.params import ParamTable
    from onboard.policy import POS_ERR_LIMIT_M, RlController

    rl = RlController()
    sut = ParamTable(Autopilot(rl, CascadedPidController()))
    assert sut.get("RL_POS_ERR_MAX") == POS_ERR_LIMIT_M == rl.pos_err_limit_m
    sut.set("RL_POS_ERR_MAX", 0.0)  # off
    assert rl.pos_err_limit_m == 0.0
    sut.set("RL_POS_ERR_MAX", 2.0)
    assert rl.pos_err_limit_m == 2.0 and sut.get("RL_POS_ERR_MAX") == 2.0
    for bad in (-0.5, 3.5, float("nan")):
        with pytest.raises(ValueError, match=r"not in|not finite"):
            sut.set("RL_POS_ERR_MAX", bad)
    assert rl.pos_err_limit_m == 2.0
    assert "RL_POS_ERR_MAX" not in ParamTable(Autopilot(CascadedPidController(), None)).names
