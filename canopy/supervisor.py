"""The supervisor behind ``canopy up``: starts, watches, restarts and stops the stack's processes.

- It holds the stack's Zenoh hub: a *router* session listening on the stack endpoint
  (default ``tcp/127.0.0.1:7447``). The children are peers that connect to it and find each
  other through it; outside tools connect to it as clients.
- Each child is a separate OS process (``python -m sim_bridge|onboard|ground_station``, and
  when asked the flight recorder ``canopy.recorder``, the ROS 2 view ``canopy.ros2_bridge``
  and the live Foxglove server ``canopy.foxglove_bridge``). Its liveliness token
  (``<ns>/<vid>/alive/<process>``, the module's last name) tells the supervisor it is up; a child
  that exits while the stack runs is restarted with exponential back-off (configurable, on
  by default); the back-off resets after the child stayed up ``healthy_after_s``. A child
  that exits with :data:`~protocol.process.EXIT_CONFIG` (it cannot run as configured, e.g.
  its MAVLink UDP port is taken) is not restarted: its last error line is kept
  (:meth:`Supervisor.fatal_errors`), :meth:`Supervisor.wait_until_alive` returns at once,
  and ``canopy up`` / ``canopy fly`` stop with that message.
- Secure mode (``canopy up --secure``, or an endpoint that is not loopback): the hub listens
  on ``tls/…`` (same host and port), every child gets ``--certs DIR`` and its role's
  certificate, the hub and every child enforce the access control of
  :mod:`protocol.security`; missing certificates are made on first use
  (:func:`canopy.certs.init_certs`).
- Fleets (``canopy up --vehicles N``, :attr:`StackConfig.vehicles`): one ``sim_bridge`` steps
  the N vehicles ``cf1`` … ``cfN`` in one world; one autopilot per vehicle, named
  ``onboard@cf<k>`` (MAVLink system id ``k``); one ``ground_station`` relays every vehicle's
  MAVLink (API link of vehicle k on the API port + k − 1, all GCS links to one port), flies
  fleet missions of N vehicles with all of them and other missions with ``cf1``; with
  ``record_dir``, one recorder per vehicle (``canopy.recorder@cf<k>`` into
  ``<record_dir>/cf<k>``). Start poses: :attr:`StackConfig.starts`, or a row
  (:func:`protocol.fleet.default_row`) from ``spawn``. The health lines give each vehicle's
  step, position, stalls and collisions, so a vehicle that holds the lockstep up is named.
- Across hosts (``canopy up --processes …``, ``--zenoh-listen``, or an endpoint that is not
  loopback): each host runs the processes it is given under its own hub router; the hub
  listens on ``--zenoh-listen`` (else the endpoint) and, when that differs from the
  endpoint, connects to the endpoint: the router of the host that holds it. Routers link
  hosts, peers stay on their host (:func:`hub_zenoh_config`): the local children connect to
  the hub over loopback, the hub gossips their loopback locators to local peers only, and
  it accepts what the other hosts' routers forward (they checked it on their ingress).
  Secure mode is on whenever an address is not loopback; ``insecure`` turns it off (with a
  warning in the log).
- Shutdown (``--duration`` elapsed, Ctrl-C or SIGTERM): SIGTERM to every child, SIGKILL to
  any still alive after ``stop_timeout_s``; children also get SIGTERM from the kernel if the
  supervisor itself dies (see :func:`protocol.process.die_with_supervisor`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import zenoh

from protocol.codec import decode_vehicle_state
from protocol.conditions import DEFAULT_CONDITIONS
from protocol.errors import ProtocolError
from protocol.fleet import (
    StartPose,
    check_fleet_size,
    check_starts,
    default_row,
    fleet_vehicle_id,
    fleet_vehicle_ids,
)
from protocol.fleet import system_id as fleet_system_id
from protocol.keys import PROCESS_NAMES, Keys
from protocol.messages import VehicleState
from protocol.process import EXIT_CONFIG, NICE_ENV, SUPERVISOR_PID_ENV
from protocol.security import (
    ROLE_SUPERVISOR,
    Security,
    TlsIdentity,
    default_certs_dir,
    endpoint_host,
    is_loopback,
    needs_security,
    process_common_name,
    secure_endpoint,
)
from protocol.session import DEFAULT_ENDPOINT, ZenohConfig, lockstep_link_endpoint, open_session

logger = logging.getLogger(__name__)

CHILD_NICE = {"sim_bridge": 5, "onboard": 5, "canopy.recorder": 5}
"""``nice`` increment per child (by name, a fleet's ``@cf<k>`` left out; others 0): the
lockstep pair and the recorder, which take every core they can at ``--speed max``, yield to
the ground station, whose setpoints are late in sim time whenever it waits for a core."""


def child_nice(name: str) -> int:
    """The ``nice`` increment the supervisor asks of child ``name`` (:data:`CHILD_NICE`)."""
    return CHILD_NICE.get(name.partition(FLEET_CHILD_SEP)[0], 0)


@dataclass(frozen=True, slots=True)
class StackConfig:
    """What ``canopy up`` runs.

    Attributes:
        endpoint: Zenoh endpoint of the hub (the supervisor listens there).
        namespace: Key namespace.
        vehicle_id: Vehicle id.
        speed: Speed factor, or None for ``max``.
        forest: Forest TOML file for the vehicle world (None: no trunks).
        controller: Onboard controller name.
        policy: The RL policy (a shipped name or a file; None: the default, ``paper_track``).
        conditions: Flight conditions of the simulator: a preset name or a TOML file's path.
        log_level: Log level of every process.
        restart: Restart children that exit while the stack runs.
        backoff_initial_s: First restart delay, s (doubles per consecutive restart).
        backoff_max_s: Largest restart delay, s.
        healthy_after_s: Uptime after which the back-off resets, s.
        stop_timeout_s: Grace period between SIGTERM and SIGKILL at shutdown, s.
        log_dir: Write each child's output to ``<log_dir>/<process>.log`` (None: inherit).
        extra_args: Extra command-line arguments per process name.
        spawn: Start pose on the ground (x_m, y_m, yaw_deg), ENU (None: the origin).
        record_dir: Run the flight recorder into this folder (None: no recorder).
        secure: Mutual TLS and access control on every link (also on, whatever this says,
            when the endpoint is not loopback).
        certs_dir: The certificates of the secure bus (None: ``$XDG_STATE_HOME/canopy/certs``).
        listen: Where this host's hub router listens (None: on ``endpoint``); when it differs
            from ``endpoint``, the hub also connects to ``endpoint`` (another host's router).
        processes_here: The stack processes run on this host, a subset of
            :data:`~protocol.keys.PROCESS_NAMES` (None: all of them).
        insecure: Keep the open bus even across hosts (not recommended: anyone who reaches
            the port can fly the vehicle).
        ros2_domain: Run the ROS 2 view (:mod:`canopy.ros2_bridge`) in this ROS domain
            (None: no ROS 2 view).
        foxglove_port: Serve the live Foxglove view (:mod:`canopy.foxglove_bridge`) on
            ``ws://127.0.0.1:<port>`` (None: no Foxglove server).
        state_dir: The stack's state directory, given to onboard and the ground station
            (what a vehicle keeps across restarts, :mod:`protocol.state_dir`; None: their
            default, ``$XDG_STATE_HOME/canopy``, the environment passed through).
        vehicles: Vehicles in the world, ``cf1`` … ``cf<vehicles>`` when more than one (then
            ``vehicle_id`` must stay ``cf1``); see :mod:`protocol.fleet`.
        starts: Each vehicle's start pose ``(x_m, y_m, yaw_deg)`` on the ground, world ENU,
            in order (None: a row from ``spawn``, :func:`protocol.fleet.default_row`).
        lockstep_link: Give the simulator and the autopilot their private lockstep link
            (:mod:`protocol.session`) where the stack allows it — one vehicle, the open bus,
            both on this host (:attr:`lockstep_endpoint`); False: the lockstep over the bus.
    """

    endpoint: str = DEFAULT_ENDPOINT
    namespace: str = "canopy"
    vehicle_id: str = "cf1"
    speed: float | None = 1.0
    forest: str | None = None
    controller: str = "rl"
    policy: str | None = None
    conditions: str = DEFAULT_CONDITIONS
    log_level: str = "info"
    restart: bool = True
    backoff_initial_s: float = 0.5
    backoff_max_s: float = 8.0
    healthy_after_s: float = 10.0
    stop_timeout_s: float = 5.0
    log_dir: Path | None = None
    extra_args: dict[str, tuple[str, ...]] = field(default_factory=dict)
    spawn: tuple[float, float, float] | None = None
    record_dir: Path | None = None
    secure: bool = False
    certs_dir: Path | None = None
    listen: str | None = None
    processes_here: tuple[str, ...] | None = None
    insecure: bool = False

    @property
    def is_secure(self) -> bool:
        """True when the bus runs over mutual TLS with access control."""
        if self.insecure:
            return False
        return self.secure or needs_security(self.hub_endpoints)

    @property
    def hub_endpoints(self) -> tuple[str, ...]:
        """Where the hub listens, then where it connects (another host's router), as given."""
        if self.listen is None or self.listen == self.endpoint:
            return (self.endpoint,)
        return (self.listen, self.endpoint)

    @property
    def multi_host(self) -> bool:
        """True when this host runs part of a stack spread over hosts (see the module doc)."""
        return (self.processes_here is not None or self.listen is not None
                or not all(is_loopback(e) for e in self.hub_endpoints))

    @property
    def bus_endpoint(self) -> str:
        """The hub's endpoint as used, where this host's clients connect: ``tls/…`` in secure
        mode (same host and port); ``listen`` when given, else ``endpoint``."""
        return self._as_used(self.hub_endpoints[0])

    def _as_used(self, endpoint: str) -> str:
        return secure_endpoint(endpoint) if self.is_secure else endpoint

    @property
    def hub_listen(self) -> tuple[str, ...]:
        """Where the hub listens: :attr:`bus_endpoint`, and across hosts also the same port on
        127.0.0.1 for the local children (unless the address is loopback or unspecified,
        which covers it)."""
        own = self.bus_endpoint
        if not self.multi_host or _unspecified_or_loopback(own):
            return (own,)
        return (own, self.child_endpoint)

    @property
    def hub_connect(self) -> tuple[str, ...]:
        """The other host's router the hub connects to (none unless ``listen`` differs)."""
        return tuple(self._as_used(e) for e in self.hub_endpoints[1:])

    @property
    def child_endpoint(self) -> str:
        """Where the children connect: the hub; across hosts over loopback (same port)."""
        if not self.multi_host:
            return self.bus_endpoint
        return self._as_used(loopback_endpoint(self.hub_endpoints[0]))

    @property
    def certs(self) -> Path:
        """The certificate folder of the secure bus."""
        return self.certs_dir if self.certs_dir is not None else default_certs_dir()

    @property
    def cert_hosts(self) -> tuple[str, ...]:
        """Names the hubs are reached by that the certificates must carry besides
        ``localhost`` and ``127.0.0.1``: the hosts of the endpoint and of ``listen``, unless
        one of those or an unspecified address (``0.0.0.0``, ``::``), which no one connects
        to."""
        hosts = (endpoint_host(e) for e in self.hub_endpoints)
        return tuple(dict.fromkeys(h for h in hosts
                                   if h not in ("localhost", "127.0.0.1", "0.0.0.0", "::")))

    def security(self, cert_name: str = ROLE_SUPERVISOR) -> Security | None:
        """A session identity from the stack's certificates (None on the open bus).

        The default, ``supervisor``, is the hub's and the supervisor's own requests'.
        """
        if not self.is_secure:
            return None
        return Security(TlsIdentity.from_dir(self.certs, cert_name), namespace=self.namespace,
                        vehicle_ids=self.vehicle_ids)
    ros2_domain: int | None = None
    foxglove_port: int | None = None
    state_dir: Path | None = None
    vehicles: int = 1
    starts: tuple[StartPose, ...] | None = None
    lockstep_link: bool = True

    def __post_init__(self) -> None:
        """Validate the fleet: its size, its vehicle ids and its start poses."""
        check_fleet_size(self.vehicles)
        if self.vehicles > 1 and self.vehicle_id != fleet_vehicle_id(1):
            raise ValueError(f"a fleet's vehicles are cf1 … cf{self.vehicles}: vehicle_id "
                             f"must stay cf1, got {self.vehicle_id!r}")
        if self.starts is not None:
            object.__setattr__(self, "starts", check_starts(self.starts, self.vehicles))

    @property
    def lockstep_endpoint(self) -> str | None:
        """The lockstep link's endpoint given to the simulator and the autopilot, or None when
        the lockstep runs over the bus: asked off, a fleet (one simulator serves every
        autopilot), the secure bus (the link would bypass its TLS and access control), or a
        stack spread over hosts."""
        if not self.lockstep_link or self.vehicles != 1 or self.is_secure or self.multi_host:
            return None
        return lockstep_link_endpoint(self.bus_endpoint, self.namespace, self.vehicle_id)

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        """Every vehicle of the stack: ``(vehicle_id,)``, or ``cf1`` … ``cfN`` for a fleet."""
        return (self.vehicle_id,) if self.vehicles == 1 else fleet_vehicle_ids(self.vehicles)

    @property
    def start_poses(self) -> tuple[StartPose, ...]:
        """Each vehicle's start pose (``starts``, or the row from ``spawn``)."""
        if self.starts is not None:
            return self.starts
        return default_row(self.vehicles, self.spawn if self.spawn is not None
                           else (0.0, 0.0, 0.0))

    @property
    def processes(self) -> tuple[str, ...]:
        """The children to run: the three stack processes, then the recorder and views asked."""
        optional = {"canopy.recorder": self.record_dir, "canopy.ros2_bridge": self.ros2_domain,
                    "canopy.foxglove_bridge": self.foxglove_port}
        stack = PROCESS_NAMES if self.vehicles == 1 else fleet_processes(self.vehicles)
        if self.processes_here is not None:
            stack = tuple(name for name in stack
                          if name.partition(FLEET_CHILD_SEP)[0] in self.processes_here)
        views = tuple(name for name, on in optional.items() if on is not None)
        if self.vehicles > 1 and self.record_dir is not None:
            # A recorder per vehicle, each into <record_dir>/cf<k>.
            views = tuple(f"{RECORDER}{FLEET_CHILD_SEP}{vid}" for vid in self.vehicle_ids) + \
                tuple(v for v in views if v != RECORDER)
        return stack + views

    def child_argv(self, process: str) -> list[str]:
        """The command line of one child process (``onboard@cf<k>``: vehicle k's autopilot;
        ``extra_args`` of ``onboard`` go to every autopilot, of ``onboard@cf<k>`` to one)."""
        child = process
        process, _, vehicle_id = process.partition(FLEET_CHILD_SEP)
        vehicle_id = vehicle_id or self.vehicle_id
        argv = [sys.executable, "-m", process, "--zenoh-endpoint", self.child_endpoint,
                "--namespace", self.namespace, "--vehicle-id", vehicle_id,
                "--log-level", self.log_level]
        if self.is_secure:
            argv += ["--certs", str(self.certs),
                     "--cert", process_common_name(process, vehicle_id)]
        if process == "sim_bridge":
            argv += ["--speed", "max" if self.speed is None else repr(self.speed),
                     "--conditions", self.conditions]
            if self.forest:
                argv += ["--forest", str(self.forest)]
            if self.vehicles > 1:
                argv += ["--vehicles", str(self.vehicles)]
                for pose in self.start_poses:
                    argv += ["--spawn", *(repr(float(v)) for v in pose)]
            elif self.starts is not None:
                argv += ["--spawn", *(repr(float(v)) for v in self.starts[0])]
            elif self.spawn is not None:
                argv += ["--spawn", *(repr(float(v)) for v in self.spawn)]
        elif process == "ground_station" and self.vehicles > 1:
            argv += ["--vehicles", str(self.vehicles)]
        elif process == "onboard":
            if self.vehicles > 1:
                argv += ["--system-id",
                         str(fleet_system_id(self.vehicle_ids.index(vehicle_id) + 1))]
            argv += ["--controller", self.controller]
            if self.policy is not None:
                argv += ["--policy", self.policy]
        elif process == RECORDER:
            assert self.record_dir is not None
            argv += ["--out", str(self.record_dir if self.vehicles == 1
                                  else self.record_dir / vehicle_id)]
        elif process == "canopy.ros2_bridge":
            argv += ["--ros-domain", str(self.ros2_domain)]
        elif process == "canopy.foxglove_bridge":
            argv += ["--port", str(self.foxglove_port)]
        if process in ("canopy.ros2_bridge", "canopy.foxglove_bridge") and self.vehicles > 1:
            argv += ["--vehicles", str(self.vehicles)]  # a view of every vehicle
        if process in ("sim_bridge", "onboard") and (link := self.lockstep_endpoint):
            argv += ["--lockstep-endpoint", link]
        if self.state_dir is not None and process in ("onboard", "ground_station"):
            argv += ["--state-dir", str(self.state_dir)]
        argv += list(self.extra_args.get(process, ()))
        if child != process:
            argv += list(self.extra_args.get(child, ()))
        return argv


RECORDER = "canopy.recorder"
"""The flight recorder's module (a fleet's: ``canopy.recorder@cf<k>``, one per vehicle)."""

FLEET_CHILD_SEP = "@"
"""Joins a process and its vehicle in a fleet child's name: ``onboard@cf2``."""


def fleet_processes(n: int) -> tuple[str, ...]:
    """A fleet's stack children: one simulator, an autopilot per vehicle, one ground station."""
    return ("sim_bridge", *(f"onboard{FLEET_CHILD_SEP}{vid}" for vid in fleet_vehicle_ids(n)),
            "ground_station")


def _unspecified_or_loopback(endpoint: str) -> bool:
    return is_loopback(endpoint) or endpoint_host(endpoint) in ("0.0.0.0", "::")


def loopback_endpoint(endpoint: str) -> str:
    """The same protocol and port on 127.0.0.1: ``tcp/10.0.0.5:7447`` -> ``tcp/127.0.0.1:7447``."""
    proto, _sep, rest = endpoint.partition("/")
    address = re.split(r"[#?]", rest, maxsplit=1)[0]
    port = address.rsplit(":", 1)[-1] if ":" in address else ""
    if not port.isdigit():
        raise ValueError(f"zenoh endpoint {endpoint!r} has no port")
    return f"{proto}/127.0.0.1:{port}"


def check_processes(names: str) -> tuple[str, ...]:
    """Validate ``--processes a,b``: a non-empty subset of the stack's processes.

    Raises:
        ValueError: naming the unknown or missing names, and the valid ones.
    """
    chosen = tuple(n.strip() for n in names.split(",") if n.strip())
    unknown = [n for n in chosen if n not in PROCESS_NAMES]
    if unknown or not chosen:
        what = f"unknown process {', '.join(map(repr, unknown))}" if unknown else "no process"
        raise ValueError(f"{what}; choose from {', '.join(PROCESS_NAMES)} (comma-separated)")
    return tuple(dict.fromkeys(chosen))


def hub_zenoh_config(config: StackConfig) -> ZenohConfig:
    """The hub's router session: listen (and connect to another host's router), secured.

    Across hosts (:attr:`StackConfig.multi_host`) the routers link the hosts: the hub gossips
    to local peers only (their locators are loopback addresses, another host would dial
    itself), accepts what the other hosts' routers (certificate ``supervisor``) forward, and
    sends the simulator's state streams on with congestion control DROP: a slow link between
    hosts sheds samples instead of slowing the vehicle's lockstep.
    """
    shed = tuple(key for vid in config.vehicle_ids
                 for key in (Keys(namespace=config.namespace, vehicle_id=vid).vehicle_state,
                             Keys(namespace=config.namespace, vehicle_id=vid).vehicle_truth)
                 ) if config.multi_host else ()
    hub = ZenohConfig(mode="router", listen=config.hub_listen, connect=config.hub_connect,
                      linked_routers=config.multi_host, drop_on_congestion=shed)
    return hub.secured(config.security())


@dataclass(slots=True)
class ChildStatus:
    """What the supervisor knows about one child."""

    name: str
    process: subprocess.Popen[bytes] | None = None
    started_at: float = 0.0
    restarts: int = 0
    alive_token: bool = False
    last_exit: int | None = None
    next_start_at: float | None = None
    backoff_s: float = 0.0
    log_file: IO[bytes] | None = None
    fatal: str | None = None

    @property
    def pid(self) -> int | None:
        """Pid of the running process, if any."""
        return self.process.pid if self.process is not None and self.process.poll() is None \
            else None


class Supervisor:
    """Runs the stack. Use as a context manager, or call :meth:`start` and :meth:`shutdown`."""

    def __init__(self, config: StackConfig) -> None:
        self.config = config
        self.keys = Keys(namespace=config.namespace, vehicle_id=config.vehicle_id)
        self.children = {name: ChildStatus(name) for name in config.processes}
        # A child's liveliness token (<ns>/<vid>/alive/<token>) carries the last part of its
        # module name and its vehicle (a fleet's simulator and ground station: cf1's).
        self._by_vehicle_token: dict[tuple[str, str], str] = {}
        for name in config.processes:
            module, _, vid = name.partition(FLEET_CHILD_SEP)
            self._by_vehicle_token[(vid or config.vehicle_id, module.rsplit(".", 1)[-1])] = name
        self._by_token = {token: name for (vid, token), name in self._by_vehicle_token.items()
                          if vid == config.vehicle_id}
        """Token name -> child, of the stack's (first) vehicle."""
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._session: zenoh.Session | None = None
        self._entities: list[object] = []
        self._state_sub: zenoh.Subscriber | None = None
        self._fleet_subs: dict[str, zenoh.Subscriber] = {}
        self._fleet_last: dict[str, VehicleState] = {}
        self.last_state: VehicleState | None = None
        self.started_wall = 0.0

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> Supervisor:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.shutdown()

    def start(self) -> None:
        """Open the hub session and start every child."""
        self.started_wall = time.monotonic()
        if self.config.is_secure:
            from canopy.certs import init_certs

            made = init_certs(self.config.certs, self.config.vehicle_ids,
                              hosts=self.config.cert_hosts)
            if made:
                logger.info("made %d certificate files in %s", len(made), self.config.certs)
            logger.info("secure bus: mutual TLS on %s, access control by certificate role",
                        self.config.bus_endpoint)
        if self.config.insecure and needs_security(self.config.hub_endpoints):
            logger.warning("the bus is OPEN across hosts (insecure): anyone who reaches %s can "
                           "read the vehicle's state and fly it", self.config.bus_endpoint)
        if self.config.multi_host:
            logger.info("this host runs %s; hub listens on %s%s",
                        ", ".join(self.config.processes),
                        ", ".join(self.config.hub_listen),
                        f", connects to {', '.join(self.config.hub_connect)}"
                        if self.config.hub_connect else "")
        self._session = open_session(hub_zenoh_config(self.config))
        liveliness = self._session.liveliness()
        alive_all = (self.keys.alive_all if self.config.vehicles == 1
                     else f"{self.config.namespace}/*/alive/*")
        self._entities.append(liveliness.declare_subscriber(
            alive_all, self._on_liveliness, history=True))
        # Latest value only: the supervisor must not spend the sim's CPU decoding every state.
        self._state_sub = self._session.declare_subscriber(
            self.keys.vehicle_state, zenoh.handlers.RingChannel(1))
        self._entities.append(self._state_sub)
        for vid in self.config.vehicle_ids[1:]:
            sub = self._session.declare_subscriber(
                Keys(self.config.namespace, vid).vehicle_state, zenoh.handlers.RingChannel(1))
            self._fleet_subs[vid] = sub
            self._entities.append(sub)
        if self.config.log_dir is not None:
            self.config.log_dir.mkdir(parents=True, exist_ok=True)
        for child in self.children.values():
            self._spawn(child)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        name = Keys.process_of_alive_key(key)
        vid = key.rsplit("/", 3)[-3] if key.count("/") >= 3 else ""
        child = self.children.get(self._by_vehicle_token.get((vid, name), ""))
        alive = sample.kind == zenoh.SampleKind.PUT
        if child is None:
            if name in PROCESS_NAMES:  # one that another host runs (canopy up --processes)
                logger.info("%s (another host) %s", name, "is up" if alive else "went away")
            return
        with self._lock:
            child.alive_token = alive
        logger.info("%s %s", child.name, "is up" if alive else "went away")

    def latest_state(self) -> VehicleState | None:
        """The newest vehicle state seen on the bus (None before the first)."""
        sample = self._state_sub.try_recv() if self._state_sub is not None else None
        if sample is not None:
            # The sim's and onboard's decoders count bad input; the supervisor only watches.
            with contextlib.suppress(ProtocolError):
                self.last_state = decode_vehicle_state(sample.payload.to_bytes())
        return self.last_state

    def latest_states(self) -> dict[str, VehicleState | None]:
        """The newest state seen of each vehicle, by vehicle id (None before its first)."""
        states: dict[str, VehicleState | None] = {self.config.vehicle_ids[0]:
                                                  self.latest_state()}
        for vid, sub in self._fleet_subs.items():
            sample = sub.try_recv()
            if sample is not None:
                with contextlib.suppress(ProtocolError):
                    self._fleet_last[vid] = decode_vehicle_state(sample.payload.to_bytes())
            states[vid] = self._fleet_last.get(vid)
        return states

    def _spawn(self, child: ChildStatus) -> None:
        argv = self.config.child_argv(child.name)
        env = dict(os.environ)
        env[SUPERVISOR_PID_ENV] = str(os.getpid())
        env[NICE_ENV] = str(child_nice(child.name))
        env.setdefault("PYTHONUNBUFFERED", "1")
        stdout: IO[bytes] | None = None
        if self.config.log_dir is not None:
            if child.log_file is None:
                child.log_file = open(self.config.log_dir / f"{child.name}.log", "ab")  # noqa: SIM115
            stdout = child.log_file
        # Each child in its own process group: a terminal's Ctrl-C reaches the supervisor
        # alone, which can then land the vehicle before it stops the children (they still
        # die with the supervisor: PDEATHSIG).
        child.process = subprocess.Popen(argv, env=env, stdout=stdout,
                                         stderr=subprocess.STDOUT if stdout else None,
                                         stdin=subprocess.DEVNULL, process_group=0)
        child.started_at = time.monotonic()
        child.next_start_at = None
        logger.info("started %s (pid %d)", child.name, child.process.pid)

    def poll(self) -> None:
        """Notice exited children and restart them when their back-off has passed."""
        now = time.monotonic()
        for child in self.children.values():
            proc = child.process
            if proc is not None and proc.poll() is not None:
                child.last_exit = proc.returncode
                child.process = None
                uptime = now - child.started_at
                if proc.returncode == EXIT_CONFIG:
                    child.fatal = self._last_error_line(child) or (
                        f"{child.name} exited with {EXIT_CONFIG}: it cannot run as configured "
                        "(see its output)")
                    logger.error("%s cannot run as configured; not restarting it: %s",
                                 child.name, child.fatal)
                    continue
                if not self.config.restart:
                    logger.error("%s exited with %s; restart is off", child.name, proc.returncode)
                    continue
                if uptime >= self.config.healthy_after_s:
                    child.backoff_s = self.config.backoff_initial_s
                else:
                    child.backoff_s = min(max(child.backoff_s * 2, self.config.backoff_initial_s),
                                          self.config.backoff_max_s)
                child.next_start_at = now + child.backoff_s
                logger.warning("%s exited with %s after %.1f s; restarting in %.1f s",
                               child.name, proc.returncode, uptime, child.backoff_s)
            if child.process is None and child.next_start_at is not None \
                    and now >= child.next_start_at:
                child.restarts += 1
                self._spawn(child)

    def _last_error_line(self, child: ChildStatus) -> str | None:
        """The last ERROR line of a child's log file, without its time stamp (None: no log)."""
        if self.config.log_dir is None:
            return None
        path = self.config.log_dir / f"{child.name}.log"
        try:
            with open(path, "rb") as f:
                f.seek(max(0, path.stat().st_size - 16384))
                lines = f.read().decode(errors="replace").splitlines()
        except OSError:
            return None
        for line in reversed(lines):
            if " ERROR " in line:  # "<time> ERROR   [process] logger: message"
                text = line.split(" ERROR ", 1)[1].strip()
                return re.sub(r"^\[[^\]]*\] [\w.]+: ", "", text)
        return None

    def fatal_errors(self) -> list[str]:
        """Why each child that cannot run as configured stopped (one line each)."""
        return [f"{c.name}: {c.fatal}" for c in self.children.values() if c.fatal is not None]

    def wait_until_alive(self, timeout_s: float) -> bool:
        """Block until every child's liveliness token is seen, or the timeout; True if all up.

        Returns False at once when a child exited unable to run (:meth:`fatal_errors`).
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.poll()
            with self._lock:
                if all(c.alive_token for c in self.children.values()):
                    return True
            if any(c.fatal is not None for c in self.children.values()):
                return False
            time.sleep(0.05)
        return False

    def run(self, duration_s: float | None = None, status_period_s: float = 0.0) -> None:
        """Watch the children until :meth:`request_stop`, ``duration_s`` of wall time, or a
        child that cannot run as configured (:meth:`fatal_errors`)."""
        end = None if duration_s is None else time.monotonic() + duration_s
        next_status = time.monotonic() + status_period_s if status_period_s > 0 else None
        while not self._stop.is_set():
            self.poll()
            if self.fatal_errors():
                break
            now = time.monotonic()
            if end is not None and now >= end:
                break
            if next_status is not None and now >= next_status:
                next_status = now + status_period_s
                for line in self.summary_lines():
                    logger.info("%s", line)
            self._stop.wait(0.1)

    def request_stop(self) -> None:
        """Make :meth:`run` return (thread- and signal-safe)."""
        self._stop.set()

    @property
    def stop_requested(self) -> bool:
        """True once :meth:`request_stop` (e.g. Ctrl-C) or :meth:`shutdown` was called."""
        return self._stop.is_set()

    def shutdown(self) -> None:
        """Stop every child (SIGTERM, then SIGKILL after the grace period) and close the hub."""
        self._stop.set()
        running = [c for c in self.children.values() if c.process is not None]
        # The recorder stops last: once every publisher is gone it drains what is still in
        # flight and writes its final chunk, so nothing sent before the shutdown is lost.
        recorders = [c for c in running if c.name.partition(FLEET_CHILD_SEP)[0] == RECORDER]
        self._stop_children([c for c in running if c not in recorders])
        self._stop_children(recorders)
        for entity in self._entities:
            try:
                entity.undeclare()  # type: ignore[attr-defined]
            except zenoh.ZError:
                logger.debug("undeclare failed at shutdown", exc_info=True)
        self._entities.clear()
        if self._session is not None:
            self._session.close()
            self._session = None
        for child in self.children.values():
            if child.log_file is not None:
                child.log_file.close()
                child.log_file = None

    def _stop_children(self, children: list[ChildStatus]) -> None:
        """SIGTERM each child, then wait; SIGKILL one still alive after the grace period."""
        for child in children:
            if child.process is not None and child.process.poll() is None:
                child.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + self.config.stop_timeout_s
        for child in children:
            proc = child.process
            if proc is None:
                continue
            try:
                proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                logger.warning("%s did not stop within %.1f s; killing it", child.name,
                               self.config.stop_timeout_s)
                proc.kill()
                proc.wait(timeout=5.0)
            child.last_exit = proc.returncode
            child.process = None
            child.next_start_at = None

    # ------------------------------------------------------------------ reporting

    def summary_lines(self) -> list[str]:
        """One health line per process, then one for the vehicle loop."""
        lines = []
        now = time.monotonic()
        with self._lock:
            for child in self.children.values():
                pid = child.pid
                up = f"up {now - child.started_at:6.1f} s" if pid is not None else "down"
                lines.append(
                    f"{child.name:<22} pid {pid if pid is not None else '-':>7}  {up}  "
                    f"alive-token {'yes' if child.alive_token else 'no '}  "
                    f"restarts {child.restarts}  last-exit "
                    f"{child.last_exit if child.last_exit is not None else '-'}")
        wall = now - self.started_wall
        fleet = self.config.vehicles > 1
        for vid, state in self.latest_states().items():
            label = f"vehicle {vid}" if fleet else "vehicle"
            if state is None:
                lines.append(f"{label:<22} no state received")
                continue
            x, y, z = state.pos_world_m
            lines.append(
                f"{label:<22} step {state.step_id}  sim {state.t_sim_s:.2f} s in {wall:.1f} s "
                f"wall  pos ({x:.2f}, {y:.2f}, {z:.2f}) m  stalls {state.stall_count}  "
                f"rejected-cmds {state.rejected_commands}  collisions {state.collision_count}")
        return lines


def install_signal_handlers(supervisor: Supervisor) -> None:
    """SIGTERM and SIGINT make the supervisor stop its children and return."""

    def handler(signum: int, _frame: object) -> None:
        logger.info("received %s: shutting the stack down", signal.Signals(signum).name)
        supervisor.request_stop()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
