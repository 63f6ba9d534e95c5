"""The RL policy: the paper's MLP actor, its weights file, and the flight-side controller.

The actor is the paper's network: ``17 → 64 → 64 → 4``, tanh on the hidden layers and a
linear output, the mean of the action distribution (flight uses the mean: deterministic).
The observation normalisation used in training is folded into the first layer when the
trainer exports the weights, so the shipped network takes the raw 17-vector of
:mod:`onboard.observation` and its output goes through :func:`onboard.action.action_to_rpm`
(which clips to [−1, 1]). The same class and the same loader serve training (export,
smoke test, evaluation) and flight.

Weights file: a ``torch.save`` of ``{"format": POLICY_FORMAT, "state_dict": {...}}`` with
float32 tensors (about 25 kB), loaded with ``weights_only=True`` (no code is unpickled).
Beside it, ``<stem>.json`` holds the metadata (seed, steps, wall time, eval numbers, git
revision) and the observation the policy expects, ``"observation": {"kind": "paper"|"track",
"version": N}`` (:class:`onboard.observation.ObservationSpec`; no field: ``paper`` v1).
:meth:`Policy.load` refuses a policy whose observation this code does not build.

The controller (:class:`RlController`) adds integral action around the policy (on by default):
a slow world-frame integrator of the position error shifts the position reference the policy
sees, so an airframe off nominal (mass, kf) hovers on the reference instead of a few cm off;
it limits the position error the policy sees to :data:`POS_ERR_LIMIT_M` (a reference
governor: a far reference is approached through a point at most that far ahead); and a
``track`` policy is fed the reference acceleration less the horizontal push its thrust does
not explain (:mod:`onboard.disturbance`).

Flight runs one observation per 100 Hz tick through :class:`SingleForward`, a float64 numpy
copy of the actor on preallocated buffers (for one 17-vector it is cheaper than any torch call;
it equals the torch actor up to float32 rounding). Batches (training, tests) go through torch,
single-threaded under ``torch.inference_mode`` (:meth:`Policy.act`).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from onboard.action import action_to_rpm_scalar
from onboard.controllers.base import MotorRpm, Reference
from onboard.disturbance import DisturbanceObserver
from onboard.observation import (
    ACT_DIM,
    OBS_DIM,
    PAPER_OBSERVATION,
    ObservationNoise,
    ObservationSpec,
    build_observation_scalar,
)
from onboard.policy_files import (  # noqa: F401 - re-exported, the callers' names stay
    DEFAULT_POLICY,
    DEFAULT_POLICY_PATH,
    POLICY_DIR,
    policy_path,
)
from protocol.airframe import CONTROL_DT_S, CRAZYFLIE_21, VehicleParams
from protocol.messages import VehicleState

logger = logging.getLogger(__name__)

HIDDEN_SIZES = (64, 64)
"""Hidden layer widths of the paper's actor (and critic)."""
POLICY_FORMAT = "canopy-policy-v1"
"""Tag stored in every weights file."""


class ActorMlp(nn.Module):
    """The paper's actor: ``OBS_DIM → 64 → 64 → ACT_DIM``, tanh hidden, linear output.

    Args:
        obs_dim: Input size (17).
        act_dim: Output size (4).
        hidden: Hidden layer widths.
    """

    def __init__(
        self, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM, hidden: tuple[int, ...] = HIDDEN_SIZES
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        size = obs_dim
        for width in hidden:
            layers += [nn.Linear(size, width), nn.Tanh()]
            size = width
        layers.append(nn.Linear(size, act_dim))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Mean action of (B, obs_dim) observations, (B, act_dim) (unclipped)."""
        return self.net(obs)

    @property
    def first_layer(self) -> nn.Linear:
        """The input layer (where the observation normalisation gets folded in)."""
        return self.net[0]  # type: ignore[return-value]


def metadata_path(weights_path: str | Path) -> Path:
    """The metadata JSON beside a weights file: ``<stem>.json``."""
    return Path(weights_path).with_suffix(".json")


def save_policy(
    path: str | Path, actor: ActorMlp, metadata: dict[str, Any] | None = None
) -> Path:
    """Write the actor's weights (and its metadata JSON beside it).

    Args:
        path: Weights file to write (``.pt``); parent folders are created.
        actor: The network (with any normalisation already folded in).
        metadata: JSON-serialisable run facts; written to :func:`metadata_path`.

    Returns:
        The weights path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().to(torch.float32).cpu().clone() for k, v in actor.state_dict().items()}
    torch.save({"format": POLICY_FORMAT, "state_dict": state}, path)
    if metadata is not None:
        metadata_path(path).write_text(json.dumps(metadata, indent=2, sort_keys=True) + "\n")
    logger.info("saved policy to %s", path)
    return path


def load_actor(path: str | Path = DEFAULT_POLICY_PATH) -> ActorMlp:
    """Load an :class:`ActorMlp` from a weights file written by :func:`save_policy`.

    Raises:
        ValueError: if the file is not a canopy policy.
    """
    blob = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != POLICY_FORMAT:
        raise ValueError(f"{path} is not a {POLICY_FORMAT} weights file")
    actor = ActorMlp()
    actor.load_state_dict(blob["state_dict"])
    actor.eval()
    return actor


def load_metadata(path: str | Path = DEFAULT_POLICY_PATH) -> dict[str, Any]:
    """The metadata JSON of a weights file ({} if there is none)."""
    meta = metadata_path(path)
    return json.loads(meta.read_text()) if meta.exists() else {}


Action = tuple[float, float, float, float]
"""One action, a value per motor (motor order of :mod:`protocol.airframe`), in [−1, 1]."""


class SingleForward:
    """The actor's forward pass for one observation: float64 numpy on preallocated buffers.

    Each layer's bias is folded into its weight matrix as a last column and each layer's input
    buffer ends in a constant 1, so a layer is one ``np.dot(..., out=...)`` and, on the hidden
    layers, one in-place ``np.tanh``. The buffers are reused: one instance serves one caller
    at a time (not thread-safe).

    Args:
        actor: The network whose weights are copied (later changes to it are not seen).
    """

    def __init__(self, actor: ActorMlp) -> None:
        linears = [m for m in actor.modules() if isinstance(m, nn.Linear)]
        weights = [np.hstack([m.weight.detach().cpu().double().numpy(),
                              m.bias.detach().cpu().double().numpy()[:, None]])
                   for m in linears]
        # inputs[k] = (input of layer k, 1); layer k writes into inputs[k + 1][:-1]
        inputs = [np.ones(m.in_features + 1) for m in linears]
        self._obs = inputs[0][:-1]
        self._hidden = [(np.ascontiguousarray(w), src, dst[:-1])
                        for w, src, dst in zip(weights[:-1], inputs[:-1], inputs[1:],
                                               strict=True)]
        self._last = (np.ascontiguousarray(weights[-1]), inputs[-1])
        self._out = np.empty(linears[-1].out_features)

    def __call__(self, obs: Sequence[float]) -> list[float]:
        """The network's (unclipped) output for one (OBS_DIM,) observation."""
        self._obs[:] = obs
        for weight, src, dst in self._hidden:
            np.dot(weight, src, out=dst)
            np.tanh(dst, out=dst)
        weight, src = self._last
        np.dot(weight, src, out=self._out)
        out: list[float] = self._out.tolist()
        return out


class Policy:
    """Deterministic (mean) action of a trained actor (numpy for one observation, torch for many).

    Args:
        actor: The network; or use :meth:`load`.
        single_thread: Set torch to one intra-op thread (what flight wants).
        observation: The observation the network expects (:meth:`load` reads it from the
            metadata).
    """

    def __init__(self, actor: ActorMlp, *, single_thread: bool = True,
                 observation: ObservationSpec = PAPER_OBSERVATION) -> None:
        if single_thread:
            torch.set_num_threads(1)
        self.actor = actor.eval()
        self.observation = observation
        # The batched path calls torch.addmm / tanh on cached (in, out) weights: no nn.Module
        # call overhead (same numbers as ``actor(x)``).
        linears = [m for m in actor.modules() if isinstance(m, nn.Linear)]
        self._layers = [(m.weight.detach().t().contiguous(), m.bias.detach().clone())
                        for m in linears]
        self._single = SingleForward(actor)

    @classmethod
    def load(cls, path: str | Path = DEFAULT_POLICY_PATH, *, single_thread: bool = True) -> Policy:
        """Load a weights file written by :func:`save_policy` and the observation it expects.

        Raises:
            ValueError: not a canopy policy, or its metadata names an observation kind or
                version this code does not build.
        """
        try:
            spec = ObservationSpec.from_metadata(load_metadata(path))
        except ValueError as exc:
            raise ValueError(f"refusing policy {path}: {exc}") from None
        return cls(load_actor(path), single_thread=single_thread, observation=spec)

    def act(self, obs: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Mean action(s), clipped to [−1, 1].

        Args:
            obs: (OBS_DIM,) or (N, OBS_DIM) observation(s) from :mod:`onboard.observation`.

        Returns:
            (ACT_DIM,) or (N, ACT_DIM) float64.
        """
        x = np.asarray(obs, dtype=np.float32)
        with torch.inference_mode():
            h = torch.from_numpy(np.atleast_2d(x))
            last = len(self._layers) - 1
            for i, (weight_t, bias) in enumerate(self._layers):
                h = torch.addmm(bias, h, weight_t)
                if i < last:
                    h = torch.tanh(h)
            out = np.clip(h.numpy().astype(np.float64), -1.0, 1.0)
        return out[0] if x.ndim == 1 else out

    def act_single(self, obs: Sequence[float]) -> Action:
        """Mean action of one observation in plain floats, clipped to [−1, 1] (NaN stays NaN).

        The flight path (:class:`SingleForward`); equals :meth:`act` up to float32 rounding.

        Args:
            obs: (OBS_DIM,) observation, e.g. :func:`onboard.observation.build_observation_scalar`.
        """
        a0, a1, a2, a3 = self._single(obs)
        # min(max(a, −1), 1) with ``a`` first keeps a NaN (as np.clip does)
        return (min(max(a0, -1.0), 1.0), min(max(a1, -1.0), 1.0),
                min(max(a2, -1.0), 1.0), min(max(a3, -1.0), 1.0))


INTEGRATOR_GAIN_PER_S = 1.0
"""Default gain k_i of the controller's position integrator, 1/s."""
INTEGRATOR_LIMIT_M = 0.1
"""Default clamp of each component of the integrator's reference shift, m (anti-windup)."""
INTEGRATOR_ACTIVE_ERR_M = 0.1
"""The integrator only runs while the position error is below this, m (no wind-up on steps)."""
INTEGRATOR_ACTIVE_VEL_ERR_M_S = 0.02
"""... and the velocity error ``‖v − v*‖`` below this, m/s (no wind-up on an approach)."""
POS_ERR_LIMIT_M = 1.0
"""Default limit of the position error the policy sees, m (``RL_POS_ERR_MAX``; 0: none).

The policy was trained from starts up to 2 m from the target, but on an airframe off nominal
(the mismatch corners) the steep manoeuvre of a far start with a large yaw error can flip
it. A reference further than this is handed to the policy as the point this far along the
line towards it, as PX4 bounds its position loop. It does not act while a reference is
tracked (errors of centimetres). What it does and the sweep that chose the value: README,
"Integral action and the reference governor"."""


def checked_pos_err_limit_m(value: float) -> float:
    """``value`` as a limit of the position error the policy sees, m (0: none).

    Raises:
        ValueError: Not finite, or negative.
    """
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"pos_err_limit_m must be finite and >= 0, got {value}")
    return float(value)


class RlController:
    """The RL policy behind the onboard :class:`~onboard.controllers.base.Controller` interface.

    Each tick builds the policy's observation (:attr:`Policy.observation`: ``paper``, or
    ``track`` with the reference's velocity and yaw-rate feed-forward) from the state, the
    reference and the last action (:func:`onboard.observation.build_observation_scalar`, the
    one-vehicle twin of the batched builder training uses), runs the policy
    (:meth:`Policy.act_single`) and maps the action to rpm
    (:func:`onboard.action.action_to_rpm_scalar`), all in plain floats. Non-finite outputs are
    passed through for the autopilot's runtime-assurance monitor to see.

    Integral action (``integrator_enabled``, on by default): classic integral augmentation
    around the inner (policy) loop. Per tick, in the world frame,
    ``i += k_i·(p* − p)·dt`` (dt = :data:`protocol.airframe.CONTROL_DT_S`), each component
    clamped to ±``integrator_limit_m``, and the policy sees the position reference ``p* + i``.
    It integrates only while ``‖p* − p‖ <`` :data:`INTEGRATOR_ACTIVE_ERR_M` and
    ``‖v − v*‖ <`` :data:`INTEGRATOR_ACTIVE_VEL_ERR_M_S` (conditional integration: a far start,
    a step or the end of an approach does not wind it up) and restarts from zero on
    :meth:`reset` (which the autopilot calls on a mode change). The onboard parameter
    table's ``RL_INT_EN`` maps to :attr:`integrator_enabled` (a change takes effect at once and
    clears the integrator).

    Reference governor (``pos_err_limit_m``, :data:`POS_ERR_LIMIT_M` by default; 0: off): when
    the reference the policy would see (``p* + i``) is further than the limit from the
    vehicle, the policy sees instead the point at the limit on the straight line to it (its
    velocity and yaw references unchanged). ``RL_POS_ERR_MAX`` maps to
    :attr:`pos_err_limit_m`.

    Disturbance feed-forward (``disturbance_observer_enabled``, on by default; a ``track``
    policy only, the ``paper`` observation has no acceleration to carry it): a
    :class:`~onboard.disturbance.DisturbanceObserver` estimates the horizontal acceleration
    the vehicle's thrust does not explain (wind, gusts, model error), and the policy sees the
    reference acceleration ``a* − d`` (the vehicle asked to accelerate against it). Cleared on
    :meth:`reset`; ``RL_DOB_EN`` maps to :attr:`disturbance_observer_enabled`.

    Args:
        policy: The policy (default: the shipped one).
        params: Vehicle parameters (nominal hover rpm of the action mapping).
        noise: Observation noise to add (evaluation only; flight reads real sensors).
        rng: Generator for the noise.
        integrator_enabled: Integral action on (default) or off.
        integrator_gain_per_s: k_i, 1/s.
        integrator_limit_m: Clamp of each world component of the shift, m.
        pos_err_limit_m: Largest position error the policy sees, m (0: no limit).
        disturbance_observer_enabled: The disturbance feed-forward on (default) or off.
    """

    name = "rl"

    def __init__(
        self,
        policy: Policy | None = None,
        params: VehicleParams = CRAZYFLIE_21,
        *,
        noise: ObservationNoise | None = None,
        rng: np.random.Generator | None = None,
        integrator_enabled: bool = True,
        integrator_gain_per_s: float = INTEGRATOR_GAIN_PER_S,
        integrator_limit_m: float = INTEGRATOR_LIMIT_M,
        pos_err_limit_m: float = POS_ERR_LIMIT_M,
        disturbance_observer_enabled: bool = True,
    ) -> None:
        if not (math.isfinite(integrator_gain_per_s) and integrator_gain_per_s >= 0.0):
            raise ValueError(f"integrator_gain_per_s must be finite and >= 0, "
                             f"got {integrator_gain_per_s}")
        if not (math.isfinite(integrator_limit_m) and integrator_limit_m >= 0.0):
            raise ValueError(f"integrator_limit_m must be finite and >= 0, "
                             f"got {integrator_limit_m}")
        self.policy = policy if policy is not None else Policy.load()
        self.params = params
        self.noise = noise
        self.rng = rng
        self._integrator_enabled = bool(integrator_enabled)
        self.integrator_gain_per_s = float(integrator_gain_per_s)
        self.integrator_limit_m = float(integrator_limit_m)
        self.pos_err_limit_m = pos_err_limit_m
        self.last_action: Action = (0.0, 0.0, 0.0, 0.0)  # the previous, clipped action
        self.integrator_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # world ENU shift, m
        self.disturbance = DisturbanceObserver(params)
        self._dob_enabled = bool(disturbance_observer_enabled)
        self.reset()

    @property
    def integrator_enabled(self) -> bool:
        """Whether the position integrator runs (``RL_INT_EN``); setting it clears it."""
        return self._integrator_enabled

    @integrator_enabled.setter
    def integrator_enabled(self, value: bool) -> None:
        self._integrator_enabled = bool(value)
        self.integrator_m = (0.0, 0.0, 0.0)

    @property
    def disturbance_observer_enabled(self) -> bool:
        """Whether the disturbance feed-forward runs (``RL_DOB_EN``); setting it clears it."""
        return self._dob_enabled

    @disturbance_observer_enabled.setter
    def disturbance_observer_enabled(self, value: bool) -> None:
        self._dob_enabled = bool(value)
        self.disturbance.reset()

    @property
    def pos_err_limit_m(self) -> float:
        """Largest position error the policy sees, m (0: no limit; ``RL_POS_ERR_MAX``)."""
        return self._pos_err_limit_m

    @pos_err_limit_m.setter
    def pos_err_limit_m(self, value: float) -> None:
        self._pos_err_limit_m = checked_pos_err_limit_m(value)

    def reset(self) -> None:
        """Forget the last action (back to hover, a = 0), clear the integrator and the
        disturbance estimate."""
        self.last_action = (0.0, 0.0, 0.0, 0.0)
        self.integrator_m = (0.0, 0.0, 0.0)
        self.disturbance.reset()

    def _update_integrator(self, state: VehicleState, reference: Reference) -> None:
        if not self._integrator_enabled:
            return
        (rx, ry, rz), (px, py, pz) = reference.pos_world_m, state.pos_world_m
        ex, ey, ez = rx - px, ry - py, rz - pz
        if not (math.isfinite(ex) and math.isfinite(ey) and math.isfinite(ez)):
            return
        vx, vy, vz = state.vel_world_m_s
        rvx, rvy, rvz = reference.vel_world_m_s or (0.0, 0.0, 0.0)
        if (math.hypot(ex, ey, ez) < INTEGRATOR_ACTIVE_ERR_M
                and math.hypot(vx - rvx, vy - rvy, vz - rvz) < INTEGRATOR_ACTIVE_VEL_ERR_M_S):
            k, lim = self.integrator_gain_per_s, self.integrator_limit_m
            ix, iy, iz = self.integrator_m
            self.integrator_m = (min(max(ix + k * ex * CONTROL_DT_S, -lim), lim),
                                 min(max(iy + k * ey * CONTROL_DT_S, -lim), lim),
                                 min(max(iz + k * ez * CONTROL_DT_S, -lim), lim))

    def compute(self, state: VehicleState, reference: Reference, t_sim_s: float) -> MotorRpm:
        """One control tick: state and reference → commanded rpm of motors 0..3."""
        self._update_integrator(state, reference)
        (rx, ry, rz), (ix, iy, iz) = reference.pos_world_m, self.integrator_m
        target = (rx + ix, ry + iy, rz + iz)
        limit = self._pos_err_limit_m
        if limit > 0.0:
            (px, py, pz) = state.pos_world_m
            ex, ey, ez = target[0] - px, target[1] - py, target[2] - pz
            dist = math.sqrt(ex * ex + ey * ey + ez * ez)
            if dist > limit:  # NaN: False; a non-finite reference stays non-finite
                k = limit / dist
                target = (px + k * ex, py + k * ey, pz + k * ez)
        tracks = self.policy.observation.tracks  # else the feed-forward stays out (None)
        acc = reference.acc_world_m_s2 if tracks else None
        dob = tracks and self._dob_enabled
        if dob:
            dx, dy = self.disturbance.update(t_sim_s, state.vel_world_m_s, state.quat_world_xyzw)
            ax, ay, az = acc or (0.0, 0.0, 0.0)
            acc = (ax - dx, ay - dy, az)
        obs = build_observation_scalar(
            pos_world_m=state.pos_world_m, vel_world_m_s=state.vel_world_m_s,
            quat_world_xyzw=state.quat_world_xyzw, omega_body_rad_s=state.omega_body_rad_s,
            target_pos_world_m=target,
            target_yaw_enu_rad=reference.yaw_enu_rad, last_action=self.last_action,
            noise=self.noise, rng=self.rng,
            target_vel_world_m_s=(reference.vel_world_m_s or (0.0, 0.0, 0.0)) if tracks else None,
            target_yaw_rate_rad_s=(reference.yaw_rate_enu_rad_s or 0.0) if tracks else None,
            target_acc_world_m_s2=acc)
        self.last_action = self.policy.act_single(obs)
        rpm = action_to_rpm_scalar(self.last_action, self.params)
        if dob:
            self.disturbance.commanded(rpm)
        return rpm
