"""``python -m canopy.fuzz``: fuzz the running stack's inputs while it hovers; check it holds.

The stack (pid controller, paper conditions, its own state directory) takes off to 1 m and
hovers in LOITER; then :class:`FrameFuzzer` sends ``--frames`` datagrams to the ground
station's UDP gateway (its GCS link, as a second tool would), paced at ``--rate``:

- ``random``: random bytes (0–279);
- ``truncated``: a valid frame cut short (at least its CRC's last byte is missing);
- ``bitflip``: a valid frame with 1–3 bytes changed (a bad CRC, length or header);
- ``message``: a valid MAVLink 2 frame (right CRC) of every ``common.xml`` message type in
  turn, every field random (NaN, ±inf and extremes among the floats, random strings and
  arrays), with random target ids (``--targeted`` of them addressed to the vehicle, 1/1,
  half of those with a command or parameter id it handles; never a SETUP_SIGNING, see
  :data:`NEVER_TARGETED`).

and :class:`PayloadFuzzer` puts ``--zenoh-payloads`` invalid payloads on every key the stack
subscribes to (random bytes, random msgpack, the message's own map with one field broken) and
sends as many malformed queries to its queryables. Nothing the fuzzer sends is a valid vehicle
state or motor command: on the open loopback bus a *valid* one would be obeyed, by design.

Checks (``fuzz.json`` in ``--out``, exit 0 only if all hold):

- no process died or restarted;
- every frame that reached the vehicle is counted: onboard ``received == handled + dropped +
  local_link_refused``; nothing was lost on the way (datagrams and bytes sent = the gateway's;
  the gateway's frames = what onboard received from it);
- every accepted command is logged: onboard's "accepted" log lines = the ACCEPTED
  COMMAND_ACKs on ``mavlink/down``;
- every invalid Zenoh payload is counted by its consumer (onboard's rejected states, the
  simulator's rejected motor commands);
- with ``--signing``: no fuzzed frame was handled (onboard ``handled`` = the frames of the
  test's own signed client) and the hover error (truth against the LOITER target) stays
  below ``--max-hover-error`` (5 cm).

``make fuzz`` runs 10⁵ frames signed and unsigned.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import socket
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"

import msgpack
import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from protocol.px4 import MavCmd

logger = logging.getLogger(__name__)

FRAME_KINDS = ("random", "truncated", "bitflip", "message")
"""What :class:`FrameFuzzer` makes."""

INVALID_FRAME_KINDS = frozenset({"random", "truncated", "bitflip"})
"""Kinds that are never a valid frame (the vehicle must drop every one)."""

MESSAGE_TYPES: tuple[type[mavlink.MAVLink_message], ...] = tuple(
    mavlink.mavlink_map[i] for i in sorted(mavlink.mavlink_map))
"""Every message type of pymavlink's ``common`` dialect (``common.xml``), by id."""

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}
_SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 3.4e38, 1e-38,
                   1.0, -1.0, 21196.0)


def random_field(rng: np.random.Generator, ftype: str, length: int) -> Any:
    """A random value for one field of a pymavlink message (an array when ``length``)."""
    if ftype == "char":
        n = int(rng.integers(0, max(length, 1) + 1))
        return bytes(rng.integers(0, 256, size=n, dtype=np.uint8))
    if length:
        return [random_field(rng, ftype, 0) for _ in range(length)]
    if ftype in ("float", "double"):
        roll = rng.random()
        if roll < 0.2:
            return _SPECIAL_FLOATS[int(rng.integers(len(_SPECIAL_FLOATS)))]
        if roll < 0.6:
            return float(rng.normal(0.0, 10.0))
        return float(rng.uniform(-1e6, 1e6))
    lo, hi = _INT_RANGES[ftype]
    roll = rng.random()
    if roll < 0.2:
        return (lo, hi, 0, 1)[int(rng.integers(4))]
    if hi > 2**62:  # numpy's integers() wants int64 bounds
        return int.from_bytes(rng.bytes(8), "little") % (hi - lo + 1) + lo
    return int(rng.integers(lo, hi, endpoint=True))


NEVER_TARGETED = frozenset({mavlink.MAVLINK_MSG_ID_SETUP_SIGNING})
"""Never addressed to the vehicle (``target_system`` 2..255): from the gateway's loopback link
a SETUP_SIGNING is obeyed (as it should be), and a random key would end an unsigned run's
coverage (the vehicle still decodes, checks and counts each one)."""

_COMMAND_IDS = tuple(int(c) for c in MavCmd)
_PARAM_IDS = ("MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "COM_DL_LOSS_T", "COM_FAIL_ACT_T",
              "OFB_TRUST_RAD", "GF_NORTH_MIN", "GF_DOWN_MAX", "CP_PKP_XY", "RL_INT_EN",
              "RL_POS_ERR_MAX", "RL_DOB_EN")


def random_message(rng: np.random.Generator, cls: type[mavlink.MAVLink_message], *,
                   targeted: bool,
                   target: tuple[int, int] = (1, 1)) -> mavlink.MAVLink_message:
    """A message of type ``cls`` with every field random.

    ``targeted``: addressed to ``target``, and then half the time with a command id the
    vehicle handles (COMMAND_LONG/INT) or a parameter id it has (PARAM_*), so the fuzz
    reaches the handlers and not only their "unsupported" answers.
    """
    values: list[Any] = []
    targeted = targeted and cls.id not in NEVER_TARGETED
    # pymavlink lists the types in field order but the array lengths in wire order.
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    deep = targeted and rng.random() < 0.5
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        length = lengths[name]
        if name == "target_system" and cls.id in NEVER_TARGETED:
            values.append(int(rng.integers(2, 256)))
        elif targeted and name == "target_system":
            values.append(target[0])
        elif targeted and name == "target_component":
            values.append(target[1])
        elif deep and name == "command" and ftype == "uint16_t" and not length:
            values.append(_COMMAND_IDS[int(rng.integers(len(_COMMAND_IDS)))])
        elif deep and name == "param_id" and ftype == "char":
            values.append(_PARAM_IDS[int(rng.integers(len(_PARAM_IDS)))].encode())
        else:
            values.append(random_field(rng, ftype, length))
    return cls(*values)


class FrameFuzzer:
    """Fuzzed MAVLink frames, reproducible from a seed.

    Args:
        seed: Random seed.
        targeted: Fraction of ``message`` frames addressed to the vehicle (1/1); the others
            get uniform random target ids (0 included: broadcast).
        weights: Relative frequency of each of :data:`FRAME_KINDS`.
        source: Our MAVLink system and component id.
    """

    def __init__(self, seed: int, *, targeted: float = 0.0,
                 weights: tuple[float, float, float, float] = (0.3, 0.15, 0.15, 0.4),
                 source: tuple[int, int] = (246, 191)) -> None:
        self.rng = np.random.default_rng(seed)
        self.targeted = targeted
        p = np.asarray(weights, dtype=float)
        self._p = p / p.sum()
        self._mav = mavlink.MAVLink(None, srcSystem=source[0], srcComponent=source[1])
        self._order = list(range(len(MESSAGE_TYPES)))
        self._next = len(self._order)
        self.counts = dict.fromkeys(FRAME_KINDS, 0)
        self.types_sent: set[str] = set()

    def _message_type(self) -> type[mavlink.MAVLink_message]:
        """Every message type once, in a random order, then again (a shuffled cycle)."""
        if self._next >= len(self._order):
            self.rng.shuffle(self._order)
            self._next = 0
        self._next += 1
        return MESSAGE_TYPES[self._order[self._next - 1]]

    def valid_frame(self) -> bytes:
        """One valid frame (right CRC) of the next message type, random fields and targets."""
        cls = self._message_type()
        targeted = bool(self.rng.random() < self.targeted)
        frame = bytes(random_message(self.rng, cls, targeted=targeted).pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256
        self.types_sent.add(cls.msgname)
        return frame

    def frame(self) -> tuple[str, bytes]:
        """One fuzzed frame and its kind."""
        kind = FRAME_KINDS[int(self.rng.choice(len(FRAME_KINDS), p=self._p))]
        self.counts[kind] += 1
        if kind == "random":
            return kind, self.rng.bytes(int(self.rng.integers(0, 280)))
        frame = bytearray(self.valid_frame())
        if kind == "truncated":
            return kind, bytes(frame[: int(self.rng.integers(0, len(frame)))])
        if kind == "bitflip":
            for _ in range(int(self.rng.integers(1, 4))):
                frame[int(self.rng.integers(len(frame)))] ^= int(self.rng.integers(1, 256))
            return kind, bytes(frame)
        return kind, bytes(frame)

    def frames(self, n: int) -> Iterator[tuple[str, bytes]]:
        """``n`` fuzzed frames."""
        for _ in range(n):
            yield self.frame()


# ----------------------------------------------------------------------------- Zenoh payloads


def _valid_maps() -> dict[str, dict[str, Any]]:
    """A valid msgpack map of each message the stack decodes (to break one field of)."""
    from protocol.codec import encode
    from protocol.messages import MotorCommand, PlannedReference, VehicleState

    state = VehicleState(step_id=1, t_sim_s=0.01, pos_world_m=(0.0, 0.0, 1.0),
                         vel_world_m_s=(0.0, 0.0, 0.0), quat_world_xyzw=(0.0, 0.0, 0.0, 1.0),
                         omega_body_rad_s=(0.0, 0.0, 0.0), motor_rpm=(0.0,) * 4)
    motors = MotorCommand(1, 0.01, (0.0,) * 4)
    reference = PlannedReference(seq=1, t_sim_s=0.01, pos_world_m=(0.0, 0.0, 1.0),
                                 vel_world_m_s=(0.0, 0.0, 0.0), acc_world_m_s2=(0.0, 0.0, 0.0),
                                 yaw_enu_rad=0.0, yaw_rate_enu_rad_s=0.0, segment_index=0,
                                 segment_kind=0, target_index=-1)
    return {name: msgpack.unpackb(encode(msg)) for name, msg in
            (("state", state), ("motors", motors), ("reference", reference))}


def _broken(rng: np.random.Generator, body: dict[str, Any]) -> dict[str, Any]:
    """``body`` with one field broken: NaN, a wrong type, missing, or a wrong version."""
    out = dict(body)
    key = list(out)[int(rng.integers(len(out)))]
    roll = int(rng.integers(4))
    if roll == 0 or key == "v":
        out["v"] = int(body["v"]) + int(rng.integers(1, 1000))  # never the right version
    elif roll == 1:
        del out[key]
    elif roll == 2:
        out[key] = "not a number"
    else:
        value = out[key]
        out[key] = [math.nan] * len(value) if isinstance(value, list) else math.nan
        if isinstance(value, bool | str):
            out[key] = {"bad": 1}
    return out


def _random_object(rng: np.random.Generator, depth: int = 0) -> Any:
    roll = int(rng.integers(7 if depth < 3 else 5))
    if roll == 0:
        return int(rng.integers(-(2**31), 2**31))
    if roll == 1:
        return float(rng.normal()) if rng.random() < 0.8 else math.nan
    if roll == 2:
        return rng.bytes(int(rng.integers(0, 20))).hex()
    if roll == 3:
        return rng.bytes(int(rng.integers(0, 20)))
    if roll == 4:
        return None
    if roll == 5:
        return [_random_object(rng, depth + 1) for _ in range(int(rng.integers(0, 5)))]
    return {str(_random_object(rng, depth + 1)): _random_object(rng, depth + 1)
            for _ in range(int(rng.integers(0, 5)))}


class PayloadFuzzer:
    """Invalid payloads for the stack's Zenoh keys (never a valid state or motor command)."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self._maps = _valid_maps()

    def payload(self, message: str | None) -> bytes:
        """Random bytes, random msgpack, or (for ``message`` ``state``/``motors``/``reference``)
        its map with one field broken."""
        roll = int(self.rng.integers(3 if message is not None else 2))
        if roll == 0:
            return self.rng.bytes(int(self.rng.integers(0, 300)))
        if roll == 1:
            return bytes(msgpack.packb(_random_object(self.rng), use_bin_type=True))
        return bytes(msgpack.packb(_broken(self.rng, self._maps[str(message)]),
                                   use_bin_type=True))


# ----------------------------------------------------------------------------- the run


@dataclass
class FuzzConfig:
    """One fuzzing run.

    Attributes:
        frames: Datagrams to send to the UDP gateway.
        signing: Run the vehicle with a signing key (the test's client signs; the fuzzer
            does not know the key).
        zenoh_payloads: Invalid payloads per Zenoh key (and malformed queries per queryable).
        seed: Random seed of the fuzzers.
        rate_hz: Datagrams per second of wall time (paced, so no layer drops them).
        targeted: Fraction of valid messages addressed to the vehicle.
        speed: The simulator's speed factor.
        max_hover_error_m: The hover bar with signing on, m (truth vs the LOITER target).
        out: Folder for the stack's logs and ``fuzz.json``.
        endpoint: Zenoh endpoint of the stack (None: a free loopback port).
    """

    frames: int = 100_000
    signing: bool = True
    zenoh_payloads: int = 1000
    seed: int = 1
    rate_hz: float = 2000.0
    targeted: float = 0.25
    speed: float = 1.0
    max_hover_error_m: float = 0.05
    out: Path = Path("runs/fuzz")
    endpoint: str | None = None


@dataclass
class FuzzResult:
    """What a run measured, and which checks failed (``failures`` empty: all held)."""

    config: dict[str, Any]
    frames_sent: dict[str, int] = field(default_factory=dict)
    message_types_sent: int = 0
    zenoh_payloads_sent: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    hover_error_max_m: float | None = None
    hover_samples: int = 0
    onboard: dict[str, int] = field(default_factory=dict)
    gateway: dict[str, int] = field(default_factory=dict)
    accepted_logged: int = 0
    accepted_acks: int = 0
    client_frames: int = 0
    sim_rejected_commands: int = 0
    processes: dict[str, dict[str, Any]] = field(default_factory=dict)
    tracebacks: int = 0
    failures: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every check held."""
        return not self.failures


_STATS = re.compile(r"(\w+)=(\d+)")


def _stats_line(log: str, marker: str) -> dict[str, int]:
    lines = [ln for ln in log.splitlines() if marker in ln]
    return {k: int(v) for k, v in _STATS.findall(lines[-1])} if lines else {}


def _wait(predicate: Callable[[], bool], timeout_s: float, what: str,
          every: Callable[[], None] | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise RuntimeError(f"timed out after {timeout_s} s waiting for {what}")
        if every is not None:
            every()
        time.sleep(0.02)


def run_fuzz(config: FuzzConfig, progress: Callable[[str], None] = print) -> FuzzResult:
    """Start the stack, hover, fuzz, stop; check what the stack counted and logged."""
    from pymavlink import mavutil

    from canopy.supervisor import StackConfig, Supervisor
    from onboard.mavlink import signing_key_from_passphrase
    from protocol.codec import decode_vehicle_state
    from protocol.errors import ProtocolError
    from protocol.frames import ned_to_enu
    from protocol.keys import Keys
    from protocol.session import ZenohConfig, free_loopback_port, open_session

    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    result = FuzzResult(config={k: str(v) if isinstance(v, Path) else v
                                for k, v in asdict(config).items()})
    endpoint = config.endpoint or f"tcp/127.0.0.1:{free_loopback_port()}"
    namespace = f"fuzz{uuid.uuid4().hex[:8]}"
    keys = Keys(namespace=namespace)
    api_port, gcs_port, gateway_port = (free_loopback_port(socket.SOCK_DGRAM) for _ in range(3))
    onboard_args: tuple[str, ...] = ("--param", "COM_DL_LOSS_T=0")  # no GCS heartbeat needed
    key = None
    if config.signing:
        key_file = out / "signing.key"
        key_file.write_text("canopy fuzz passphrase\n")
        key = signing_key_from_passphrase("canopy fuzz passphrase")
        onboard_args += ("--signing-key-file", str(key_file))
    stack = StackConfig(
        endpoint=endpoint, namespace=namespace, speed=config.speed, controller="pid",
        log_dir=out / "logs", log_level="info", restart=False, state_dir=out / "state",
        # The lockstep over the bus: on the private lockstep link (the default) the simulator
        # and the autopilot read no state or motor command from the bus, so the fuzzer's
        # payloads on those keys would reach no decoder; the link's own bad input is tested in
        # tests/sim_bridge/test_node.py and tests/onboard/test_node.py.
        lockstep_link=False,
        extra_args={"ground_station": ("--api-port", str(api_port), "--gcs-port",
                                       str(gcs_port), "--gcs-local-port", str(gateway_port)),
                    "onboard": onboard_args})
    for old in (out / "logs").glob("*.log"):
        old.unlink()  # the checks read this run's logs only
    frames = FrameFuzzer(config.seed, targeted=config.targeted)
    payloads = PayloadFuzzer(config.seed + 1)
    acks_accepted = [0]
    truth: list[tuple[float, float, float]] = []
    hovering = [False]
    started = time.monotonic()
    with Supervisor(stack) as supervisor:
        if not supervisor.wait_until_alive(60.0):
            raise RuntimeError(f"the stack did not come up: {supervisor.fatal_errors()}")
        pids = {name: c.pid for name, c in supervisor.children.items()}
        client = mavutil.mavlink_connection(f"udpin:127.0.0.1:{api_port}", source_system=245,
                                            source_component=190)
        if key is not None:
            client.setup_signing(key, sign_outgoing=True)
        session = open_session(ZenohConfig.for_client(endpoint))
        down_parser = mavlink.MAVLink(None)
        down_parser.robust_parsing = True

        def on_down(sample: Any) -> None:
            try:
                msg = down_parser.decode(bytearray(sample.payload.to_bytes()))
            except Exception:
                return
            if msg.get_type() == "COMMAND_ACK" and msg.result == mavlink.MAV_RESULT_ACCEPTED:
                acks_accepted[0] += 1

        def on_truth(sample: Any) -> None:
            if hovering[0]:
                try:
                    s = decode_vehicle_state(sample.payload.to_bytes())
                except ProtocolError:  # our own fuzz payloads on the truth key
                    return
                truth.append(s.pos_world_m)

        subs = [session.declare_subscriber(keys.mavlink_down, on_down),
                session.declare_subscriber(keys.vehicle_truth, on_truth)]
        latest: dict[str, Any] = {}

        def pump() -> None:
            while (msg := client.recv_match(blocking=False)) is not None:
                latest[msg.get_type()] = msg

        try:
            progress("stack up; taking off to 1 m")
            _wait(lambda: "SYS_STATUS" in latest and bool(
                latest["SYS_STATUS"].onboard_control_sensors_health
                & mavlink.MAV_SYS_STATUS_PREARM_CHECK), 30, "pre-arm checks", pump)
            client.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                         1, 0, 0, 0, 0, 0, 0)
            _wait(lambda: "HEARTBEAT" in latest and bool(latest["HEARTBEAT"].base_mode & 128),
                  10, "armed", pump)
            nan = math.nan
            client.mav.command_long_send(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0,
                                         nan, nan, nan, nan, nan, nan, 1.0)
            _wait(lambda: "EXTENDED_SYS_STATE" in latest
                  and latest["EXTENDED_SYS_STATE"].landed_state == 2
                  and latest["HEARTBEAT"].custom_mode == (4 << 16) | (3 << 24)
                  and "POSITION_TARGET_LOCAL_NED" in latest, 60, "LOITER at 1 m", pump)
            time.sleep(2.0)  # settle
            pump()
            t = latest["POSITION_TARGET_LOCAL_NED"]
            target = tuple(float(v) for v in ned_to_enu((t.x, t.y, t.z)))
            hovering[0] = True
            progress(f"hovering at {target}; fuzzing {config.frames} frames at "
                     f"{config.rate_hz:.0f}/s and {config.zenoh_payloads} payloads per key")
            fuzz_started = time.monotonic()
            result.zenoh_payloads_sent = _fuzz_zenoh(session, keys, payloads,
                                                     config.zenoh_payloads)
            sent = _fuzz_udp(frames, config.frames, config.rate_hz, gateway_port, pump)
            result.frames_sent = dict(frames.counts)
            result.message_types_sent = len(frames.types_sent)
            time.sleep(2.0)  # let the last frames through, and watch the hover a little more
            pump()
            hovering[0] = False
            result.wall_s = round(time.monotonic() - fuzz_started, 2)
            result.client_frames = int(client.mav.total_packets_sent)
            state = supervisor.latest_state()
            result.sim_rejected_commands = state.rejected_commands if state is not None else 0
            for name, child in supervisor.children.items():
                result.processes[name] = {"restarts": child.restarts, "alive": child.pid
                                          is not None, "same_pid": child.pid == pids[name],
                                          "last_exit": child.last_exit}
        finally:
            for sub in subs:
                sub.undeclare()
            session.close()
            client.close()
    onboard_log = (out / "logs" / "onboard.log").read_text(errors="replace")
    gs_log = (out / "logs" / "ground_station.log").read_text(errors="replace")
    result.onboard = _stats_line(onboard_log, "onboard stopped:")
    rejected = re.findall(r"(\d+) states answered, (\d+) rejected", onboard_log)
    if rejected:
        result.onboard["rejected_states"] = int(rejected[-1][1])
    result.gateway = _stats_line(gs_log, "gateway datagrams_up=")
    result.accepted_logged = len(re.findall(
        r"onboard\.mavlink\.endpoint: (command \d+ from \d+/\d+ accepted|SET_MODE .* accepted)",
        onboard_log))
    result.accepted_acks = acks_accepted[0]
    result.tracebacks = sum(log.count("Traceback") for log in (onboard_log, gs_log))
    if truth:
        errors = [math.dist(p, target) for p in truth]
        result.hover_error_max_m = round(max(errors), 4)
        result.hover_samples = len(errors)
    _check(result, config, sent)
    result.wall_s = round(result.wall_s, 2)
    (out / "fuzz.json").write_text(json.dumps(asdict(result), indent=1))
    progress(f"done in {time.monotonic() - started:.0f} s: {'OK' if result.ok else 'FAILED'}")
    return result


def _fuzz_zenoh(session: Any, keys: Any, payloads: PayloadFuzzer, n: int) -> dict[str, int]:
    """``n`` invalid payloads on every subscribed key, ``n`` malformed queries per queryable."""
    targets = {keys.vehicle_state: "state", keys.vehicle_truth: "state",
               keys.vehicle_motors: "motors", keys.gs_reference: "reference",
               keys.mavlink_up: None, keys.mavlink_down: None, keys.mavlink_local: None}
    sent: dict[str, int] = {}
    for key, message in targets.items():
        pub = session.declare_publisher(key)
        for _ in range(n):
            pub.put(payloads.payload(message))
            time.sleep(0.0002)
        pub.undeclare()
        sent[key] = n
    for key in (keys.mission, keys.world):
        for _ in range(max(1, n // 10)):
            list(session.get(key, payload=payloads.payload(None), timeout=1.0))
        sent[key] = max(1, n // 10)
    return sent


def _fuzz_udp(frames: FrameFuzzer, n: int, rate_hz: float, port: int,
              pump: Callable[[], None]) -> dict[str, int]:
    """Send ``n`` fuzzed datagrams to the gateway at ``rate_hz``; the datagrams and bytes."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    start = time.monotonic()
    count = n_bytes = 0
    try:
        for i, (_kind, frame) in enumerate(frames.frames(n)):
            sock.sendto(frame, ("127.0.0.1", port))
            count += 1
            n_bytes += len(frame)
            if i % 100 == 99:
                pump()
                ahead = (i + 1) / rate_hz - (time.monotonic() - start)
                if ahead > 0:
                    time.sleep(ahead)
    finally:
        sock.close()
    return {"datagrams": count, "bytes": n_bytes}


def _check(result: FuzzResult, config: FuzzConfig, sent: dict[str, int]) -> None:
    f = result.failures
    for name, p in result.processes.items():
        if not (p["alive"] and p["same_pid"] and p["restarts"] == 0):
            f.append(f"{name} died or restarted: {p}")
    ob, gw = result.onboard, result.gateway
    if not ob or not gw:
        f.append("no end-of-run counters in the onboard / ground-station logs")
        return
    # The gateway counts the test client's datagrams (API link) with the fuzzer's (GCS link);
    # pymavlink sends one frame per datagram.
    fuzz_datagrams = gw["datagrams_up"] - result.client_frames
    if fuzz_datagrams != sent["datagrams"]:
        f.append(f"the gateway received {fuzz_datagrams} fuzz datagrams of {sent['datagrams']}")
    zenoh_to_vehicle = (result.zenoh_payloads_sent.get(_key_ending(result, "mavlink/up"), 0)
                        + result.zenoh_payloads_sent.get(_key_ending(result, "mavlink/local"), 0))
    from_gateway = gw["frames_up"] + gw["setup_signing_relayed"]
    # The mission daemon's own frames (its 1 Hz idle heartbeats) go on until the ground station
    # stops, which may be just after the autopilot logged its count: the last one or two may
    # not have been received. Every other source stops before the stack does: exact.
    from_daemon = gw.get("daemon_frames_up", 0)
    exact = from_gateway + zenoh_to_vehicle
    if not exact + max(0, from_daemon - DAEMON_SHUTDOWN_SLACK) <= ob["received"] \
            <= exact + from_daemon:
        f.append(f"onboard received {ob['received']} frames, the gateway relayed "
                 f"{from_gateway}, the mission daemon sent {from_daemon} and the fuzzer put "
                 f"{zenoh_to_vehicle} on the bus")
    dropped = ob["undecodable"] + ob["unknown"] + ob["bad_signature"] + ob["invalid"]
    if ob["received"] != ob["handled"] + dropped + ob["local_link_refused"]:
        f.append(f"onboard counters do not add up: {ob}")
    if result.accepted_logged != result.accepted_acks:
        f.append(f"{result.accepted_acks} commands ACCEPTED on mavlink/down but "
                 f"{result.accepted_logged} logged as accepted")
    n_state = result.zenoh_payloads_sent.get(_key_ending(result, "vehicle/state"), 0)
    if ob.get("rejected_states", 0) < n_state:
        f.append(f"onboard rejected {ob.get('rejected_states')} states of {n_state} invalid")
    n_motors = result.zenoh_payloads_sent.get(_key_ending(result, "vehicle/motors"), 0)
    if result.sim_rejected_commands < n_motors:
        f.append(f"the simulator rejected {result.sim_rejected_commands} motor commands of "
                 f"{n_motors} invalid")
    if result.tracebacks:
        f.append(f"{result.tracebacks} tracebacks in the logs (a handler raised)")
    if config.signing:
        if ob["handled"] != result.client_frames:
            f.append(f"with signing on, onboard handled {ob['handled']} frames but the signed "
                     f"client sent {result.client_frames}: a fuzzed frame got through")
        if result.hover_error_max_m is None or \
                result.hover_error_max_m >= config.max_hover_error_m:
            f.append(f"hover error {result.hover_error_max_m} m (bar {config.max_hover_error_m})")


DAEMON_SHUTDOWN_SLACK = 2
"""Idle heartbeats the ground station may send after the autopilot stopped counting."""


def _key_ending(result: FuzzResult, suffix: str) -> str:
    return next((k for k in result.zenoh_payloads_sent if k.endswith(suffix)), suffix)


def main(argv: list[str] | None = None) -> int:
    """``python -m canopy.fuzz``: one fuzzing run; exit 0 if every check held."""
    parser = argparse.ArgumentParser(prog="python -m canopy.fuzz", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    d = FuzzConfig()
    parser.add_argument("--frames", type=int, default=d.frames, help="datagrams to send")
    parser.add_argument("--no-signing", dest="signing", action="store_false",
                        help="run the vehicle without a signing key")
    parser.add_argument("--zenoh-payloads", type=int, default=d.zenoh_payloads,
                        help="invalid payloads per Zenoh key")
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--rate", type=float, default=d.rate_hz, help="datagrams per second")
    parser.add_argument("--targeted", type=float, default=d.targeted,
                        help="fraction of valid messages addressed to the vehicle")
    parser.add_argument("--speed", type=float, default=d.speed, help="sim speed factor")
    parser.add_argument("--out", type=Path, default=d.out, help="logs and fuzz.json")
    args = parser.parse_args(argv)
    if args.frames < 0 or args.zenoh_payloads < 0 or not args.rate > 0 \
            or not 0.0 <= args.targeted <= 1.0:
        parser.error("--frames and --zenoh-payloads must be >= 0, --rate > 0, "
                     "--targeted in [0, 1]")
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    result = run_fuzz(FuzzConfig(frames=args.frames, signing=args.signing,
                                 zenoh_payloads=args.zenoh_payloads, seed=args.seed,
                                 rate_hz=args.rate, targeted=args.targeted, speed=args.speed,
                                 out=args.out))
    summary = {k: v for k, v in asdict(result).items() if k != "config"}
    print(json.dumps(summary, indent=1))
    for failure in result.failures:
        print(f"FAILED: {failure}", file=sys.stderr)
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
