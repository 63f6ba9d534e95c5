"""The PyBullet vehicle: pure stepping core, no Zenoh, no clocks.

:class:`VehicleSim` owns one PyBullet world (ground plane, forest trunks as static
cylinders, the Crazyflie) and steps it one 100 Hz control tick at a time: five 2 ms physics
substeps (500 Hz). Each substep

1. moves every rotor's speed towards its command through the first-order lag
   (exact discretisation ``rpm += (cmd − rpm)·(1 − exp(−dt/τ))``), after clamping the
   command to the motor's range [0, max_rpm];
2. maps the four rotor speeds through the mixer (:attr:`VehicleParams.mixer`) to the total
   thrust along body +z and the body torques — thrust ``kf·rpm²`` at each motor position
   plus the yaw reaction ``±km·rpm²`` — and applies them (rotated to the world frame) at the
   centre of mass together with the optional wind force. For a rigid body this is exactly
   the sum of the four motor forces at their positions; two PyBullet calls instead of five,
   and world-frame application avoids PyBullet's link-frame torque quirk on the base;
3. calls ``stepSimulation``.

PyBullet's default velocity damping is switched off so the body obeys the model above and
nothing else (free fall is ½gt²). Frames: world ENU, body FLU; PyBullet returns world-frame
angular velocity, which is rotated into the body frame for :class:`VehicleState`.

Collisions: a contact with a trunk counts as a collision when it begins; a contact with the
ground counts when the body meets it faster than ``ground_collision_speed_m_s`` (so resting on
the ground before take-off, or a gentle landing, does not).

Fleets: :class:`FleetSim` puts N vehicles into one world (one ground, one forest). Every
control tick each vehicle's rotors and forces are advanced per substep and the world is
stepped once per substep for all of them (:func:`step_together`), so they meet each other as
rigid bodies; a contact with another vehicle counts as a collision for both when it begins,
like a trunk. A lone :class:`VehicleSim` is the fleet of one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pybullet
from pybullet_utils.bullet_client import BulletClient

from protocol.airframe import CONTROL_DT_S, CRAZYFLIE_21, VehicleParams
from protocol.conditions import Noise, Wind
from protocol.frames import (
    quat_xyzw_from_yaw_rad_scalar,
    rotation_matrix_from_quat_xyzw_scalar,
)
from protocol.messages import VehicleState
from sim_bridge.params import PHYSICS_DT_S, PHYSICS_SUBSTEPS
from sim_bridge.urdf import write_urdf

if TYPE_CHECKING:
    from protocol.forest import Forest

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SimConfig:
    """Options of the vehicle simulation.

    Attributes:
        ground_collision_speed_m_s: Impact speed above which meeting the ground is a collision.
        noise: Odometry noise on the published state (the truth is kept apart).
        wind: Steady wind force and horizontal gusts (see :mod:`protocol.conditions`).
        seed: Seed of the noise and gust generator (its streams restart at the first
            spin-up of the rotors, so a flight of one seed meets the same draws).
    """

    ground_collision_speed_m_s: float = 0.8
    noise: Noise = field(default_factory=Noise)
    wind: Wind = field(default_factory=Wind)
    seed: int = 0


@dataclass(slots=True)
class LinkStats:
    """Counters of the lockstep link, kept by the process shell and stamped on every state.

    Attributes:
        stall_count: Lockstep stalls so far.
        rejected_commands: Motor commands dropped so far.
    """

    stall_count: int = 0
    rejected_commands: int = 0


#: Most child shapes PyBullet puts into one compound collision shape
#: (``MAX_COMPOUND_COLLISION_SHAPES`` of its shared-memory API; more are silently dropped).
TRUNKS_PER_BODY = 16


def trunk_groups(trunks: Sequence[tuple[float, float]], size: int = TRUNKS_PER_BODY,
                 ) -> list[list[int]]:
    """Trunk indices in spatially compact groups of at most ``size`` (axis positions, m).

    The trunks sorted along x are cut into strips of ``size·⌊√(n/size)⌋``, each strip sorted
    along y and cut into groups, so that every group's bounding box is a small patch of the
    forest and the broadphase culls the groups far from a vehicle.
    """
    order = sorted(range(len(trunks)), key=lambda i: (trunks[i][0], trunks[i][1]))
    strip = size * max(1, math.isqrt(max(1, len(trunks) // size)))
    groups: list[list[int]] = []
    for start in range(0, len(order), strip):
        column = sorted(order[start:start + strip], key=lambda i: trunks[i][1])
        groups.extend(column[k:k + size] for k in range(0, len(column), size))
    return groups


class _World:
    """One PyBullet world: the client, the ground plane, the trunks and the vehicles in it.

    The trunks are static cylinders, up to :data:`TRUNKS_PER_BODY` to a body (one compound
    shape, a maximal-coordinates rigid body) rather than a body each: PyBullet steps every
    static body of its default (multibody) kind in every substep, which made the paper
    forest's 200 trunks cost several times the vehicle's own physics; grouped, they cost a
    small fraction of it (``benchmarks/bench_forest_physics.py``, README "Performance"). The
    contacts are the same cylinders'; :meth:`trunk_at` tells which trunk a contact touched.
    """

    def __init__(self, gravity_m_s2: float, forest: Forest | None) -> None:
        self.client = BulletClient(connection_mode=pybullet.DIRECT)
        self.cid: int = self.client._client
        c = self.client
        c.resetSimulation()
        c.setGravity(0.0, 0.0, -gravity_m_s2)
        c.setPhysicsEngineParameter(fixedTimeStep=PHYSICS_DT_S, numSubSteps=1,
                                    deterministicOverlappingPairs=1)
        plane = c.createCollisionShape(pybullet.GEOM_PLANE)
        self.ground_id: int = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=plane)
        self.trunk_bodies: dict[int, list[int]] = {}
        """Body id -> the indices (into ``forest.trunks``) of the trunks it holds."""
        self._trunks: list[tuple[float, float, float]] = []
        if forest is not None:
            self._trunks = [(t.x_m, t.y_m, t.radius_m) for t in forest.trunks]
            for group in trunk_groups([(x, y) for x, y, _ in self._trunks]):
                trunks = [forest.trunks[i] for i in group]
                n = len(trunks)
                frames = [[t.x_m, t.y_m, t.height_m / 2] for t in trunks]
                radii = [t.radius_m for t in trunks]
                lengths = [t.height_m for t in trunks]
                shape = c.createCollisionShapeArray([pybullet.GEOM_CYLINDER] * n, radii=radii,
                                                    lengths=lengths,
                                                    collisionFramePositions=frames)
                visual = c.createVisualShapeArray([pybullet.GEOM_CYLINDER] * n, radii=radii,
                                                  lengths=lengths,
                                                  visualFramePositions=frames,
                                                  rgbaColors=[[0.45, 0.3, 0.15, 1]] * n)
                body = c.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape,
                                         baseVisualShapeIndex=visual,
                                         useMaximalCoordinates=True)
                self.trunk_bodies[body] = group
        self.vehicles: list[VehicleSim] = []
        self.vehicle_names: dict[int, str] = {}
        """Body id -> the name of the vehicle it is (collision logs)."""

    def trunk_at(self, body_id: int, point_world_m: Sequence[float]) -> int | None:
        """The trunk of body ``body_id`` whose surface is nearest ``point_world_m`` (a contact
        point on it, world ENU, m): its index into ``forest.trunks``; None if not a trunk."""
        group = self.trunk_bodies.get(body_id)
        if group is None:
            return None
        px, py = point_world_m[0], point_world_m[1]
        trunks = self._trunks
        return min(group, key=lambda i: abs(math.hypot(px - trunks[i][0], py - trunks[i][1])
                                            - trunks[i][2]))


class VehicleSim:
    """One Crazyflie in a PyBullet world, stepped one control tick at a time.

    Args:
        params: Vehicle parameters (defaults to the Crazyflie 2.1).
        forest: Trunks to place as static cylinders (none by default; ignored when
            ``world`` is given: the world has its own).
        config: Collision threshold, noise, wind, seed.
        name: What collision logs call this vehicle (its vehicle id in a fleet).
        world: Join this existing world (of a :class:`FleetSim`) instead of building one;
            then only :func:`step_together` steps it.
    """

    def __init__(
        self,
        params: VehicleParams = CRAZYFLIE_21,
        forest: Forest | None = None,
        config: SimConfig | None = None,
        *,
        name: str = "vehicle",
        world: _World | None = None,
    ) -> None:
        self.params = params
        self.config = config if config is not None else SimConfig()
        self.name = name
        self._world = world if world is not None else _World(params.gravity_m_s2, forest)
        self.forest = forest if world is None else None
        self._client = self._world.client
        self._cid = self._world.cid
        self._mixer_rows = tuple(tuple(float(v) for v in row) for row in params.mixer)
        self._alpha = (
            1.0 if params.motor_tau_s == 0 else 1.0 - math.exp(-PHYSICS_DT_S / params.motor_tau_s)
        )
        self._max_rpm = params.max_rpm
        self.link_stats = LinkStats()
        self.last_truth: VehicleState | None = None
        self._speed_before = 0.0
        self._build_world()
        self.reset()

    # ------------------------------------------------------------------ world
    def _build_world(self) -> None:
        """Load this vehicle's body into the world (ground and trunks are the world's)."""
        c = self._client
        world = self._world
        self._ground_id = world.ground_id
        # PyBullet reads the file at load time only: a throw-away folder leaves nothing behind.
        with tempfile.TemporaryDirectory(prefix="canopy-urdf-") as folder:
            urdf = write_urdf(self.params, Path(folder))
            # Each vehicle of a world loaded 1 m above the last, apart until placed by reset.
            self._body_id = c.loadURDF(str(urdf), [0, 0, 1 + len(world.vehicles)],
                                       [0, 0, 0, 1],
                                       flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
        c.changeDynamics(self._body_id, -1, linearDamping=0.0, angularDamping=0.0)
        world.vehicles.append(self)
        world.vehicle_names[self._body_id] = self.name

    @property
    def rest_height_m(self) -> float:
        """Height of the centre of mass when the vehicle rests level on the ground, m."""
        return self.params.collision_height_m / 2.0

    def reset(
        self,
        pos_world_m: tuple[float, float, float] | None = None,
        yaw_enu_rad: float = 0.0,
        *,
        quat_world_xyzw: tuple[float, float, float, float] | None = None,
        vel_world_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
        omega_body_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
        motor_rpm: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    ) -> VehicleState:
        """Put the vehicle at a pose and restart the clock at step 0.

        Args:
            pos_world_m: Centre-of-mass position, ENU, m (default: resting on the ground at
                the origin).
            yaw_enu_rad: Yaw of a level attitude, rad (ignored if ``quat_world_xyzw`` is given).
            quat_world_xyzw: Full attitude, body to world, (x, y, z, w).
            vel_world_m_s: Initial linear velocity, world frame, m/s.
            omega_body_rad_s: Initial body rates, FLU, rad/s.
            motor_rpm: Initial rotor speeds, rpm (e.g. hover, to start without a lag transient).

        Returns:
            The published state at step 0.
        """
        if pos_world_m is None:
            pos_world_m = (0.0, 0.0, self.rest_height_m)
        quat = (quat_world_xyzw if quat_world_xyzw is not None
                else quat_xyzw_from_yaw_rad_scalar(yaw_enu_rad))
        rot = rotation_matrix_from_quat_xyzw_scalar(quat)
        omega_world = rot @ np.asarray(omega_body_rad_s, dtype=float)
        c = self._client
        c.resetBasePositionAndOrientation(self._body_id, list(pos_world_m), list(quat))
        c.resetBaseVelocity(self._body_id, list(vel_world_m_s), omega_world.tolist())
        self._rpm = [min(max(float(v), 0.0), self._max_rpm) for v in motor_rpm]
        self._step_id = 0
        self._rng = np.random.default_rng(self.config.seed)
        self._gust = np.zeros(3)
        self._flight_streams = False
        self._trunks_in_contact: set[int] = set()
        self._vehicles_in_contact: set[str] = set()
        self._on_ground = False
        self._collision_count = 0
        self._last_collision = False
        self._in_contact = False
        self._update_contacts(tuple(vel_world_m_s), count=False)
        return self.state()

    # ------------------------------------------------------------------ stepping
    def _start_flight_streams(self) -> None:
        """Restart the noise and gust streams at the first tick with a rotor commanded.

        The steps a vehicle rests before its rotors first spin (the lockstep's free-wheeling,
        the stack's start, a mission's submission) depend on the wall clock, so streams drawn
        from the reset on would meet a flight of the same seed with other gusts and noise. From
        the spin-up on they are the same for the same seed: a stream of its own
        (``SeedSequence((seed, 1))``), the gust drawn from its stationary distribution.
        """
        self._flight_streams = True
        self._rng = np.random.default_rng((self.config.seed, 1))
        self._gust = np.zeros(3)
        std = self.config.wind.gust_std_n
        if self.config.wind.enabled and std > 0:
            self._gust[:2] = std * self._rng.standard_normal(2)

    def _wind_force(self) -> FloatArray:
        wind = self.config.wind
        force = np.asarray(wind.force_world_n, dtype=float)
        if wind.gust_std_n > 0:
            # Exact OU discretisation with stationary std gust_std_n, horizontal axes only.
            decay = math.exp(-PHYSICS_DT_S / wind.gust_tau_s)
            kick = self._rng.standard_normal(2)
            self._gust[:2] = decay * self._gust[:2] + (
                wind.gust_std_n * math.sqrt(1 - decay * decay) * kick)
            force = force + self._gust
        return force

    def step(self, motor_rpm_cmd: tuple[float, ...] | FloatArray) -> VehicleState:
        """Advance one control tick (5 physics substeps) holding the motor command.

        Args:
            motor_rpm_cmd: Commanded rotor speeds, rpm, motor order of :mod:`protocol.airframe`;
                clamped to [0, max_rpm].

        Returns:
            The state at the end of the tick (``step_id`` incremented).

        Raises:
            RuntimeError: the vehicle shares its world with others (step them together).
        """
        if len(self._world.vehicles) != 1:
            raise RuntimeError(f"{self.name} shares its world with "
                               f"{len(self._world.vehicles) - 1} other vehicle(s): step the "
                               "fleet (step_together / FleetSim.step), not one vehicle")
        # step_together for one vehicle, without its lists (the lone sim's hot path).
        tick = self._tick(self._clamp(motor_rpm_cmd))
        cid = self._cid
        step_simulation = pybullet.stepSimulation
        for _ in range(PHYSICS_SUBSTEPS):
            next(tick)
            step_simulation(physicsClientId=cid)
        next(tick, None)  # the tick's epilogue: rotor speeds kept, step counted
        return self._after_tick()

    def _clamp(self, motor_rpm_cmd: tuple[float, ...] | FloatArray
               ) -> tuple[float, float, float, float]:
        """The command clamped to [0, max_rpm]; ValueError unless 4 finite numbers."""
        if len(motor_rpm_cmd) != 4:
            raise ValueError(f"motor_rpm_cmd must be 4 numbers, got {motor_rpm_cmd!r}")
        top = self._max_rpm
        # A list and four plain calls: no generator frames on the hot path (a clamp keeps a
        # NaN, which the check below refuses; infinities are clamped into range).
        c0, c1, c2, c3 = [min(max(float(v), 0.0), top) for v in motor_rpm_cmd]
        isfinite = math.isfinite
        if not (isfinite(c0) and isfinite(c1) and isfinite(c2) and isfinite(c3)):
            raise ValueError(f"motor_rpm_cmd must be finite, got {motor_rpm_cmd!r}")
        return c0, c1, c2, c3

    def _tick(self, command: tuple[float, float, float, float]) -> Iterator[None]:
        """One control tick of this vehicle's rotors and forces, a substep per resumption.

        ``command``: from :meth:`_clamp`. Each resumption moves the rotors one substep towards
        the command and applies that substep's force and torque; the caller steps the world
        in between (so that every vehicle of a world is forced before each
        ``stepSimulation``). The resumption after the last substep stores the rotor speeds
        and advances the step counter.
        """
        c0, c1, c2, c3 = command
        if not self._flight_streams and (c0 > 0.0 or c1 > 0.0 or c2 > 0.0 or c3 > 0.0):
            self._start_flight_streams()
        # Scalar Python maths below: for 4-vectors it is several times faster than numpy,
        # and this loop is the sim's hot path (5 substeps per tick).
        (k0, k1, k2, k3), (x0, x1, x2, x3), (y0, y1, y2, y3), (z0, z1, z2, z3) = self._mixer_rows
        r0, r1, r2, r3 = self._rpm
        a = self._alpha
        cid = self._cid
        body = self._body_id
        wind_on = self.config.wind.enabled
        world = pybullet.WORLD_FRAME
        get_pose = pybullet.getBasePositionAndOrientation
        to_matrix = pybullet.getMatrixFromQuaternion
        apply_force = pybullet.applyExternalForce
        apply_torque = pybullet.applyExternalTorque
        for _ in range(PHYSICS_SUBSTEPS):
            r0 += (c0 - r0) * a
            r1 += (c1 - r1) * a
            r2 += (c2 - r2) * a
            r3 += (c3 - r3) * a
            s0, s1, s2, s3 = r0 * r0, r1 * r1, r2 * r2, r3 * r3
            thrust = k0 * s0 + k1 * s1 + k2 * s2 + k3 * s3
            tx = x0 * s0 + x1 * s1 + x2 * s2 + x3 * s3
            ty = y0 * s0 + y1 * s1 + y2 * s2 + y3 * s3
            tz = z0 * s0 + z1 * s1 + z2 * s2 + z3 * s3
            pos, quat = get_pose(body, physicsClientId=cid)
            m = to_matrix(quat, physicsClientId=cid)  # row-major body-to-world
            force = [m[2] * thrust, m[5] * thrust, m[8] * thrust]
            if wind_on:
                gust = self._wind_force()
                force = [force[0] + gust[0], force[1] + gust[1], force[2] + gust[2]]
            torque = [m[0] * tx + m[1] * ty + m[2] * tz,
                      m[3] * tx + m[4] * ty + m[5] * tz,
                      m[6] * tx + m[7] * ty + m[8] * tz]
            apply_force(body, -1, force, pos, world, physicsClientId=cid)
            apply_torque(body, -1, torque, world, physicsClientId=cid)
            yield
        self._rpm = [r0, r1, r2, r3]
        self._step_id += 1

    def _after_tick(self) -> VehicleState:
        """Contacts and collisions at the end of a tick, then the published state."""
        vel_world, _ = pybullet.getBaseVelocity(self._body_id, physicsClientId=self._cid)
        self._update_contacts(vel_world, count=True)
        return self.state()

    def _update_contacts(self, vel_world_m_s: tuple[float, ...], *, count: bool) -> None:
        contacts = pybullet.getContactPoints(bodyA=self._body_id, physicsClientId=self._cid)
        world = self._world
        trunks_now = {trunk for p in contacts
                      if (trunk := world.trunk_at(p[2], p[6])) is not None}
        ground_now = any(p[2] == self._ground_id for p in contacts)
        names = world.vehicle_names
        vehicles_now = ({names[p[2]] for p in contacts if p[2] in names}
                        if len(names) > 1 else set())
        collided = False
        if count:
            if trunks_now - self._trunks_in_contact:
                collided = True
                logger.warning("collision with trunk(s) %s at step %d",
                               sorted(trunks_now - self._trunks_in_contact), self._step_id)
            if vehicles_now - self._vehicles_in_contact:
                collided = True
                logger.warning("%s: collision with vehicle(s) %s at step %d", self.name,
                               ", ".join(sorted(vehicles_now - self._vehicles_in_contact)),
                               self._step_id)
            if ground_now and not self._on_ground:
                speed = math.hypot(*vel_world_m_s)
                impact = max(speed, self._speed_before)
                if impact > self.config.ground_collision_speed_m_s:
                    collided = True
                    logger.warning("ground impact at %.2f m/s at step %d", impact, self._step_id)
        self._speed_before = math.hypot(*vel_world_m_s)
        self._trunks_in_contact = trunks_now
        self._vehicles_in_contact = vehicles_now
        self._on_ground = ground_now
        self._in_contact = bool(trunks_now) or ground_now or bool(vehicles_now)
        self._last_collision = collided
        if collided:
            self._collision_count += 1

    # ------------------------------------------------------------------ read-out
    @property
    def step_id(self) -> int:
        """Control ticks since the last reset."""
        return self._step_id

    @property
    def t_sim_s(self) -> float:
        """Sim time since the last reset, s."""
        return self._step_id * CONTROL_DT_S

    def true_state(self) -> VehicleState:
        """The noise-free state now (link counters from :attr:`link_stats`)."""
        cid = self._cid
        pos, quat = pybullet.getBasePositionAndOrientation(self._body_id, physicsClientId=cid)
        vel, (wx, wy, wz) = pybullet.getBaseVelocity(self._body_id, physicsClientId=cid)
        m = pybullet.getMatrixFromQuaternion(quat, physicsClientId=cid)  # row-major R
        rpm = self._rpm
        stats = self.link_stats
        return VehicleState(
            self._step_id,
            self._step_id * CONTROL_DT_S,
            pos,
            vel,
            quat,
            (m[0] * wx + m[3] * wy + m[6] * wz,  # ω_body = Rᵀ ω_world
             m[1] * wx + m[4] * wy + m[7] * wz,
             m[2] * wx + m[5] * wy + m[8] * wz),
            (rpm[0], rpm[1], rpm[2], rpm[3]),
            self._in_contact,
            self._last_collision,
            self._collision_count,
            stats.stall_count,
            stats.rejected_commands,
        )

    def state(self) -> VehicleState:
        """The published odometry now: the true state plus the conditions' noise.

        The truth it was computed from is kept in :attr:`last_truth` (published apart, on
        ``vehicle/truth``).
        """
        truth = self.true_state()
        self.last_truth = truth
        noise = self.config.noise
        if not noise.enabled:
            return truth
        # One draw of 13 standard normals, in the order of the per-field draws it replaces
        # (position, velocity, body rate, quaternion), scaled and added as plain floats.
        z = self._rng.standard_normal(13).tolist()
        sp, sv, sw, sq = noise.pos_m, noise.vel_m_s, noise.omega_rad_s, noise.quat
        (px, py, pz), (vx, vy, vz) = truth.pos_world_m, truth.vel_world_m_s
        (wx, wy, wz), (qx, qy, qz, qw) = truth.omega_body_rad_s, truth.quat_world_xyzw
        qx, qy, qz, qw = qx + sq * z[9], qy + sq * z[10], qz + sq * z[11], qw + sq * z[12]
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        return VehicleState(
            step_id=truth.step_id, t_sim_s=truth.t_sim_s,
            pos_world_m=(px + sp * z[0], py + sp * z[1], pz + sp * z[2]),
            vel_world_m_s=(vx + sv * z[3], vy + sv * z[4], vz + sv * z[5]),
            quat_world_xyzw=(qx / norm, qy / norm, qz / norm, qw / norm),
            omega_body_rad_s=(wx + sw * z[6], wy + sw * z[7], wz + sw * z[8]),
            motor_rpm=truth.motor_rpm, in_contact=truth.in_contact, collision=truth.collision,
            collision_count=truth.collision_count, stall_count=truth.stall_count,
            rejected_commands=truth.rejected_commands,
        )

    @property
    def vehicles_in_contact(self) -> frozenset[str]:
        """The names of the other vehicles this one touches now."""
        return frozenset(self._vehicles_in_contact)

    def close(self) -> None:
        """Disconnect the PyBullet client (the whole world's, in a fleet)."""
        with contextlib.suppress(pybullet.error):  # already disconnected
            self._client.disconnect()


def step_together(sims: Sequence[VehicleSim],
                  commands: Sequence[tuple[float, ...] | FloatArray]) -> list[VehicleState]:
    """Advance every vehicle of one world by one control tick, each holding its command.

    ``sims`` must be every vehicle of their (one) world, in any order; ``commands[i]`` is
    ``sims[i]``'s rpm command. Per substep each vehicle's forces are applied, then the world
    steps once; after the tick each vehicle's contacts are read.

    Returns:
        Each vehicle's state at the end of the tick, in the order of ``sims``.
    """
    if len(sims) != len(commands):
        raise ValueError(f"{len(commands)} commands for {len(sims)} vehicles")
    world = sims[0]._world
    if len(sims) != len(world.vehicles) or len({id(s) for s in sims}) != len(sims) or any(
            s._world is not world for s in sims):
        raise ValueError("step_together needs every vehicle of one world, each once")
    cid = world.cid
    step_simulation = pybullet.stepSimulation
    # Every command validated before anything moves.
    clamped = [sim._clamp(cmd) for sim, cmd in zip(sims, commands, strict=True)]
    ticks = [sim._tick(cmd) for sim, cmd in zip(sims, clamped, strict=True)]
    for _ in range(PHYSICS_SUBSTEPS):
        for tick in ticks:
            next(tick)
        step_simulation(physicsClientId=cid)
    for tick in ticks:
        next(tick, None)
    return [sim._after_tick() for sim in sims]


class FleetSim:
    """N Crazyflies in one PyBullet world (one ground, one forest), stepped together.

    Args:
        names: The vehicles' names, e.g. their vehicle ids (``cf1`` … ``cfN``), in order.
        params: Vehicle parameters, the same for every vehicle.
        forest: Trunks of the world.
        config: Collision threshold, noise, wind; vehicle ``i`` (0-based) draws its noise
            and gusts from seed ``config.seed + i``.
    """

    def __init__(self, names: Sequence[str], params: VehicleParams = CRAZYFLIE_21,
                 forest: Forest | None = None, config: SimConfig | None = None) -> None:
        if not names:
            raise ValueError("a fleet needs at least one vehicle")
        if len(set(names)) != len(names):
            raise ValueError(f"vehicle names must differ, got {list(names)}")
        base = config if config is not None else SimConfig()
        first = VehicleSim(params, forest, base, name=names[0])
        self.vehicles: list[VehicleSim] = [first]
        for i, name in enumerate(names[1:], start=1):
            self.vehicles.append(VehicleSim(
                params, None, dataclasses.replace(base, seed=base.seed + i), name=name,
                world=first._world))
        self.forest = forest

    @property
    def names(self) -> list[str]:
        """The vehicles' names, in order."""
        return [v.name for v in self.vehicles]

    def reset(self, starts: Sequence[tuple[float, float, float]]) -> list[VehicleState]:
        """Put vehicle ``i`` on the ground at ``starts[i] = (x_m, y_m, yaw_rad)`` and restart
        every clock at step 0; returns the states at step 0."""
        if len(starts) != len(self.vehicles):
            raise ValueError(f"{len(starts)} start poses for {len(self.vehicles)} vehicles")
        for sim, (x_m, y_m, yaw_rad) in zip(self.vehicles, starts, strict=True):
            sim.reset((x_m, y_m, sim.rest_height_m), yaw_rad)
        # Contacts again once every body is in place (a reset reads them at its own time).
        for sim in self.vehicles:
            sim._update_contacts((0.0, 0.0, 0.0), count=False)
        return [sim.state() for sim in self.vehicles]

    def step(self, commands: Sequence[tuple[float, ...] | FloatArray]) -> list[VehicleState]:
        """One control tick of every vehicle (``commands[i]`` for vehicle ``i``)."""
        return step_together(self.vehicles, commands)

    def close(self) -> None:
        """Disconnect the world's PyBullet client."""
        self.vehicles[0].close()
