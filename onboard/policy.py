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
revision).

Inference runs single-threaded under ``torch.inference_mode`` (one 17-vector per 100 Hz tick;
extra threads only cost synchronisation).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from onboard.action import action_to_rpm
from onboard.controllers.base import MotorRpm, Reference
from onboard.observation import ACT_DIM, OBS_DIM, ObservationNoise, observation_from_state
from protocol.airframe import CRAZYFLIE_21, VehicleParams
from protocol.messages import VehicleState

logger = logging.getLogger(__name__)

HIDDEN_SIZES = (64, 64)
"""Hidden layer widths of the paper's actor (and critic)."""
POLICY_FORMAT = "canopy-policy-v1"
"""Tag stored in every weights file."""
POLICY_DIR = Path(__file__).resolve().parent / "policies"
"""Where the shipped policies live."""
DEFAULT_POLICY_PATH = POLICY_DIR / "paper_hover.pt"
"""The shipped policy with the paper's interface (17 inputs, 4 rpm outputs)."""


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


class Policy:
    """Deterministic (mean) action of a trained actor, single-threaded torch inference.

    Args:
        actor: The network; or use :meth:`load`.
        single_thread: Set torch to one intra-op thread (what flight wants).
    """

    def __init__(self, actor: ActorMlp, *, single_thread: bool = True) -> None:
        if single_thread:
            torch.set_num_threads(1)
        self.actor = actor.eval()
        # The hot path calls torch.addmm / tanh on cached (in, out) weights: no nn.Module call
        # overhead (about 3× faster for one 17-vector than ``actor(x)``; same numbers).
        linears = [m for m in actor.modules() if isinstance(m, nn.Linear)]
        self._layers = [(m.weight.detach().t().contiguous(), m.bias.detach().clone())
                        for m in linears]

    @classmethod
    def load(cls, path: str | Path = DEFAULT_POLICY_PATH, *, single_thread: bool = True) -> Policy:
        """Load a weights file written by :func:`save_policy`."""
        return cls(load_actor(path), single_thread=single_thread)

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


class RlController:
    """The RL policy behind the onboard :class:`~onboard.controllers.base.Controller` interface.

    Each tick builds the paper's observation from the state, the reference and the last action
    (:func:`onboard.observation.observation_from_state`), runs the policy and maps the action
    to rpm (:func:`onboard.action.action_to_rpm`). Non-finite outputs are passed through for
    the autopilot's runtime-assurance monitor to see.

    Args:
        policy: The policy (default: the shipped one).
        params: Vehicle parameters (nominal hover rpm of the action mapping).
        noise: Observation noise to add (evaluation only; flight reads real sensors).
        rng: Generator for the noise.
    """

    name = "rl"

    def __init__(
        self,
        policy: Policy | None = None,
        params: VehicleParams = CRAZYFLIE_21,
        *,
        noise: ObservationNoise | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.policy = policy if policy is not None else Policy.load()
        self.params = params
        self.noise = noise
        self.rng = rng
        self.reset()

    def reset(self) -> None:
        """Forget the last action (back to hover, a = 0)."""
        self.last_action = np.zeros(ACT_DIM)

    def compute(self, state: VehicleState, reference: Reference, t_sim_s: float) -> MotorRpm:
        """One control tick: state and pose reference → commanded rpm of motors 0..3."""
        del t_sim_s  # the policy is time-invariant
        obs = observation_from_state(state, reference.pos_world_m, reference.yaw_enu_rad,
                                     self.last_action, noise=self.noise, rng=self.rng)
        action = self.policy.act(obs)
        self.last_action = action
        r0, r1, r2, r3 = (float(v) for v in action_to_rpm(action, self.params))
        return (r0, r1, r2, r3)
