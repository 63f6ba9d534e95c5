"""Random smooth reference trajectories for the tracking task (vectorised, closed form).

Every trajectory is a sum of sinusoids about a centre plus a linear yaw, evaluated in closed
form at any time ``t`` (s since the episode start), for N trajectories at once::

    p*(t) = c + Σ_k A_k ⊙ sin(w_k·t + φ_k)      (per world axis, k = 1, 2)
    v*(t) = Σ_k A_k ⊙ w_k ⊙ cos(w_k·t + φ_k)
    a*(t) = −Σ_k A_k ⊙ w_k² ⊙ sin(w_k·t + φ_k)
    ψ*(t) = ψ0 + ψ̇*·t                            (ψ̇* constant per trajectory)

Kinds (drawn per trajectory with :data:`KIND_WEIGHTS`; bounds in :class:`TrajectoryBounds`):

- ``hold``: still (A = 0, ψ̇* = 0), a random yaw.
- ``turn``: a turn in place, |ψ̇*| uniform in [10, 60] °/s, either sign.
- ``orbit``: a horizontal circle, radius uniform in [0.3, 1.5] m, speed uniform in
  [0.1, 1] m/s (lowered where the centripetal acceleration would pass 2.5 m/s²), either
  direction, random phase; plus a slow vertical oscillation of up to 0.2 m. Yaw: a third fixed,
  a third facing along the path (ψ̇* = the orbit rate, when that is within 60 °/s), a third a
  random rate.
- ``smooth``: two random harmonics per axis, w uniform in [0.3, 1.5] rad/s, scaled so that
  the horizontal speed stays within a bound drawn uniform in [0.1, 1] m/s and the vertical
  within 0.3 m/s (|z − c_z| ≤ 0.3 m); yaw a random rate.

Every yaw rate stays within 60 °/s, every horizontal speed within 1 m/s and every vertical
speed within 0.3 m/s (by construction: ``‖v*‖ ≤ Σ_k ‖A_k ⊙ w_k‖``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

KINDS = ("hold", "turn", "orbit", "smooth")
"""The trajectory kinds."""
KIND_WEIGHTS = (0.1, 0.15, 0.4, 0.35)
"""Probability of each kind in :data:`KINDS` order."""
HARMONICS = 2
"""Sinusoids per axis."""


@dataclass(frozen=True, slots=True)
class TrajectoryBounds:
    """Bounds of the random trajectories (SI units).

    Attributes:
        radius_m: Orbit radius range, m.
        speed_m_s: Speed range (orbits; the bound of the smooth ones), m/s.
        yaw_rate_max_rad_s: Largest |ψ̇*|, rad/s.
        turn_rate_min_rad_s: Smallest |ψ̇*| of a turn in place, rad/s.
        centripetal_max_m_s2: Largest orbit centripetal acceleration, m/s².
        orbit_z_amp_m: Largest vertical oscillation of an orbit, m.
        smooth_freq_rad_s: Frequency range of the smooth harmonics, rad/s.
        smooth_z_amp_m: Largest vertical excursion of a smooth trajectory, m.
        smooth_z_speed_m_s: Largest vertical speed of a smooth trajectory, m/s.
    """

    radius_m: tuple[float, float] = (0.3, 1.5)
    speed_m_s: tuple[float, float] = (0.1, 1.0)
    yaw_rate_max_rad_s: float = math.radians(60.0)
    turn_rate_min_rad_s: float = math.radians(10.0)
    centripetal_max_m_s2: float = 2.5
    orbit_z_amp_m: float = 0.2
    smooth_freq_rad_s: tuple[float, float] = (0.3, 1.5)
    smooth_z_amp_m: float = 0.3
    smooth_z_speed_m_s: float = 0.3


@dataclass(frozen=True, slots=True)
class Setpoints:
    """N references at one time each, world ENU.

    Attributes:
        pos_world_m: (N, 3) p*, m.
        vel_world_m_s: (N, 3) v*, m/s.
        acc_world_m_s2: (N, 3) a*, m/s².
        yaw_rad: (N,) ψ*, rad (unwrapped).
        yaw_rate_rad_s: (N,) ψ̇* about world z, rad/s.
    """

    pos_world_m: FloatArray
    vel_world_m_s: FloatArray
    acc_world_m_s2: FloatArray
    yaw_rad: FloatArray
    yaw_rate_rad_s: FloatArray


_FIELDS = ("center_world_m", "amp_m", "freq_rad_s", "phase_rad", "yaw0_rad", "yaw_rate_rad_s",
           "kind")


@dataclass(slots=True)
class Trajectories:
    """N trajectories' parameters (see the module docstring).

    Attributes:
        center_world_m: (N, 3) centre c, world ENU, m.
        amp_m: (N, 3, HARMONICS) amplitudes A, m.
        freq_rad_s: (N, 3, HARMONICS) angular frequencies w, rad/s.
        phase_rad: (N, 3, HARMONICS) phases φ, rad.
        yaw0_rad: (N,) ψ0, rad.
        yaw_rate_rad_s: (N,) ψ̇*, rad/s.
        kind: (N,) index into :data:`KINDS`.
    """

    center_world_m: FloatArray
    amp_m: FloatArray
    freq_rad_s: FloatArray
    phase_rad: FloatArray
    yaw0_rad: FloatArray
    yaw_rate_rad_s: FloatArray
    kind: npt.NDArray[np.intp]

    @classmethod
    def still(cls, center_world_m: npt.ArrayLike, yaw_rad: npt.ArrayLike) -> Trajectories:
        """Still references (the hover task): ``p* = c``, ``ψ* = yaw``."""
        c = np.atleast_2d(np.asarray(center_world_m, dtype=np.float64))
        yaw = np.atleast_1d(np.asarray(yaw_rad, dtype=np.float64))
        n = max(c.shape[0], yaw.shape[0])
        zeros = np.zeros((n, 3, HARMONICS))
        return cls(np.broadcast_to(c, (n, 3)).copy(), zeros, zeros.copy(), zeros.copy(),
                   np.broadcast_to(yaw, (n,)).copy(), np.zeros(n), np.zeros(n, dtype=np.intp))

    def __len__(self) -> int:
        """N."""
        return int(self.yaw0_rad.shape[0])

    def assign(self, index: npt.NDArray[np.intp], other: Trajectories) -> None:
        """Overwrite the trajectories at ``index`` (M of them) with ``other`` (M)."""
        for name in _FIELDS:
            getattr(self, name)[index] = getattr(other, name)

    def subset(self, index: npt.NDArray[np.intp]) -> Trajectories:
        """The trajectories at ``index`` (a copy)."""
        return Trajectories(*(getattr(self, f)[index] for f in _FIELDS))

    def at(self, t_s: npt.ArrayLike) -> Setpoints:
        """The references at time(s) ``t_s`` (scalar or (N,)), s."""
        t = np.asarray(t_s, dtype=np.float64)
        t3 = t.reshape(-1, 1, 1) if t.ndim else t
        arg = self.freq_rad_s * t3 + self.phase_rad
        sin = self.amp_m * np.sin(arg)
        pos = self.center_world_m + np.sum(sin, axis=2)
        vel = np.sum(self.amp_m * self.freq_rad_s * np.cos(arg), axis=2)
        acc = -np.sum(sin * self.freq_rad_s ** 2, axis=2)
        yaw = self.yaw0_rad + self.yaw_rate_rad_s * t
        return Setpoints(pos, vel, acc, yaw, self.yaw_rate_rad_s.copy())

    def one(self, k: int) -> Trajectories:
        """The k-th trajectory alone (N = 1)."""
        return Trajectories(*(getattr(self, f)[k:k + 1] for f in _FIELDS))


def sample_trajectories(
    rng: np.random.Generator,
    center_world_m: npt.ArrayLike,
    count: int,
    bounds: TrajectoryBounds | None = None,
    kind_weights: tuple[float, ...] = KIND_WEIGHTS,
) -> Trajectories:
    """Draw ``count`` random trajectories about ``center_world_m`` ((3,) or (count, 3)).

    Args:
        rng: The generator (the only randomness).
        center_world_m: Centre(s), world ENU, m.
        count: N.
        bounds: The bounds (default :class:`TrajectoryBounds`).
        kind_weights: Probability of each kind of :data:`KINDS`.

    Returns:
        The trajectories.
    """
    b = bounds if bounds is not None else TrajectoryBounds()
    n = count
    c = np.broadcast_to(np.asarray(center_world_m, dtype=np.float64), (n, 3)).copy()
    w = np.asarray(kind_weights, dtype=np.float64)
    kind = rng.choice(len(KINDS), size=n, p=w / w.sum())
    amp = np.zeros((n, 3, HARMONICS))
    freq = np.zeros((n, 3, HARMONICS))
    phase = rng.uniform(-math.pi, math.pi, (n, 3, HARMONICS))
    yaw0 = rng.uniform(-math.pi, math.pi, n)
    ymax = b.yaw_rate_max_rad_s
    sign = rng.choice((-1.0, 1.0), size=n)
    yaw_rate = rng.uniform(-ymax, ymax, n)

    # turn in place
    turn_rate = sign * rng.uniform(b.turn_rate_min_rad_s, ymax, n)

    # orbit: x = r·sin(w t + φ + π/2) = r·cos(w t + φ), y = r·sin(w t + φ)
    radius = rng.uniform(*b.radius_m, n)
    speed = np.minimum(rng.uniform(*b.speed_m_s, n), np.sqrt(b.centripetal_max_m_s2 * radius))
    rate = sign * speed / radius
    orbit = kind == KINDS.index("orbit")
    amp[orbit, 0, 0] = radius[orbit]
    amp[orbit, 1, 0] = radius[orbit]
    freq[orbit, 0, 0] = rate[orbit]
    freq[orbit, 1, 0] = rate[orbit]
    phase[orbit, 0, 0] = phase[orbit, 1, 0] + math.pi / 2.0
    amp[orbit, 2, 0] = rng.uniform(0.0, b.orbit_z_amp_m, int(orbit.sum()))
    freq[orbit, 2, 0] = rng.uniform(*b.smooth_freq_rad_s, int(orbit.sum()))
    # orbit yaw: fixed, along the path, or a random rate
    yaw_mode = rng.integers(0, 3, n)
    orbit_yaw_rate = np.where(yaw_mode == 0, 0.0,
                              np.where((yaw_mode == 1) & (np.abs(rate) <= ymax), rate, yaw_rate))

    # smooth: random harmonics, scaled into the speed bounds
    smooth = kind == KINDS.index("smooth")
    m = int(smooth.sum())
    s_amp = rng.uniform(0.2, 1.0, (m, 3, HARMONICS))
    s_freq = rng.uniform(*b.smooth_freq_rad_s, (m, 3, HARMONICS)) * rng.choice((-1.0, 1.0),
                                                                               (m, 3, HARMONICS))
    horizontal_speed = np.sum(np.linalg.norm(s_amp[:, :2] * s_freq[:, :2], axis=1), axis=1)
    s_amp[:, :2] *= (rng.uniform(*b.speed_m_s, m) / horizontal_speed)[:, None, None]
    z_speed = np.sum(np.abs(s_amp[:, 2] * s_freq[:, 2]), axis=1)
    z_extent = np.sum(s_amp[:, 2], axis=1)
    s_amp[:, 2] *= np.minimum(b.smooth_z_speed_m_s / z_speed, b.smooth_z_amp_m / z_extent)[:, None]
    amp[smooth] = s_amp
    freq[smooth] = s_freq

    yaw_rate = np.select([kind == KINDS.index("hold"), kind == KINDS.index("turn"), orbit],
                         [np.zeros(n), turn_rate, orbit_yaw_rate], default=yaw_rate)
    return Trajectories(c, amp, freq, phase, yaw0, yaw_rate, kind)


def circle(
    center_world_m: tuple[float, float, float], radius_m: float, speed_m_s: float,
    yaw_rad: float = 0.0,
) -> Trajectories:
    """One horizontal circle (counter-clockwise, starting east of the centre), fixed yaw."""
    t = Trajectories.still(center_world_m, yaw_rad)
    rate = speed_m_s / radius_m
    t.amp_m[0, :2, 0] = radius_m
    t.freq_rad_s[0, :2, 0] = rate
    t.phase_rad[0, 0, 0] = math.pi / 2.0
    t.kind[0] = KINDS.index("orbit")
    return t
