"""Random forest generation by rejection sampling (random sequential addition).

Centres are drawn uniformly in the square (or rectangle) ``[0, size_x] × [0, size_y]``
of the world ENU frame, radii uniformly in ``radius_range_m``; a candidate is rejected
if it lies closer than the spacing rule to any trunk already accepted, if its disc
would overlap another trunk's disc, or if it falls in a keep-clear disc (e.g. around
the vehicle's start). Drawing stops when ``count`` trunks are placed or the draw budget
runs out; the count achieved is logged and is ``len(forest.trunks)``.

Density facts (``shared/reference/planning.md`` §2): in 20 × 20 m a 1 m minimum centre
spacing saturates near 290 trunks, a per-trunk spacing drawn from U[1, 2] m near 140,
and 2 m near 75. The "paper forest" is therefore 200 trunks, 20 × 20 m, ≥ 1 m centre
spacing (:func:`paper_forest`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np

from protocol.forest import Bounds, Forest, Trunk

logger = logging.getLogger(__name__)

#: The paper forest's parameters (planning.md §2; DESIGN.md scenario 1).
PAPER_FOREST_COUNT = 200
PAPER_FOREST_SIZE_M = 20.0
PAPER_FOREST_RADIUS_RANGE_M = (0.15, 0.25)
PAPER_FOREST_MIN_SPACING_M = 1.0


def generate_forest(  # noqa: PLR0917 - positional order is the documented API
    seed: int,
    count: int,
    size_m: float | tuple[float, float],
    radius_range_m: tuple[float, float],
    min_spacing_m: float,
    height_m: float = 2.0,
    max_spacing_m: float | None = None,
    *,
    z_max_m: float = 3.0,
    clear_xy_m: Sequence[tuple[float, float]] = (),
    clear_radius_m: float = 1.0,
    max_draws: int | None = None,
) -> Forest:
    """Place up to ``count`` trunks by rejection sampling.

    Args:
        seed: Seed of the ``numpy.random.Generator`` (same seed, same forest).
        count: Trunks wanted (>= 0).
        size_m: Side of the square area, m, or its (x, y) sides; the area is
            ``[0, x] × [0, y]`` in world ENU.
        radius_range_m: (min, max) trunk radius, m; drawn uniformly.
        min_spacing_m: Minimum centre-to-centre distance between trunks, m.
        height_m: Trunk height, m.
        max_spacing_m: If given, each trunk draws its own spacing uniformly in
            ``[min_spacing_m, max_spacing_m]`` and a pair must be at least the larger
            of its two spacings apart (the paper's "spacing 1-2 m").
        z_max_m: Top of the world box, m.
        clear_xy_m: Centres of keep-clear discs (x, y) in world ENU, m, e.g. the start.
        clear_radius_m: Radius of each keep-clear disc, m; no trunk surface enters it.
        max_draws: Draw budget; default ``max(20_000, 200 * count)``.

    Returns:
        The forest; ``len(forest.trunks)`` is the count achieved (≤ ``count``).

    Raises:
        ValueError: Inconsistent arguments (negative count, empty ranges, ...).
    """
    size_x, size_y = (size_m, size_m) if isinstance(size_m, int | float) else size_m
    r_lo, r_hi = radius_range_m
    s_hi = min_spacing_m if max_spacing_m is None else max_spacing_m
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    if not (size_x > 0 and size_y > 0):
        raise ValueError(f"size_m must be > 0, got {size_m}")
    if not 0 < r_lo <= r_hi:
        raise ValueError(f"radius_range_m must satisfy 0 < min <= max, got {radius_range_m}")
    if not 0 <= min_spacing_m <= s_hi:
        raise ValueError(
            f"spacing must satisfy 0 <= min_spacing_m <= max_spacing_m, "
            f"got {min_spacing_m}, {max_spacing_m}"
        )
    if height_m <= 0 or z_max_m <= 0:
        raise ValueError(f"height_m and z_max_m must be > 0, got {height_m}, {z_max_m}")
    if max_draws is None:
        max_draws = max(20_000, 200 * count)

    rng = np.random.default_rng(seed)
    # Neighbour grid: a cell holds the indices of accepted trunks whose centre is in it.
    reach = max(s_hi, 2.0 * r_hi)  # no pair closer than this matters
    cell = max(reach, 1e-3)
    grid: dict[tuple[int, int], list[int]] = {}
    xs: list[float] = []
    ys: list[float] = []
    rs: list[float] = []
    ss: list[float] = []
    clear = [(float(cx), float(cy)) for cx, cy in clear_xy_m]

    batch = 1024
    draws = 0
    while len(xs) < count and draws < max_draws:
        n = min(batch, max_draws - draws)
        cand_x = rng.uniform(0.0, size_x, n)
        cand_y = rng.uniform(0.0, size_y, n)
        cand_r = rng.uniform(r_lo, r_hi, n)
        cand_s = rng.uniform(min_spacing_m, s_hi, n) if max_spacing_m is not None else None
        for k in range(n):
            draws += 1
            x, y, r = float(cand_x[k]), float(cand_y[k]), float(cand_r[k])
            s = min_spacing_m if cand_s is None else float(cand_s[k])
            if any(math.hypot(x - cx, y - cy) < clear_radius_m + r for cx, cy in clear):
                continue
            gx, gy = int(x // cell), int(y // cell)
            ok = True
            for ix in (gx - 1, gx, gx + 1):
                for iy in (gy - 1, gy, gy + 1):
                    for j in grid.get((ix, iy), ()):
                        d = math.hypot(x - xs[j], y - ys[j])
                        if d < max(s, ss[j]) or d < r + rs[j]:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if not ok:
                continue
            grid.setdefault((gx, gy), []).append(len(xs))
            xs.append(x)
            ys.append(y)
            rs.append(r)
            ss.append(s)
            if len(xs) == count:
                break

    achieved = len(xs)
    if achieved < count:
        logger.warning(
            "forest seed %d: placed %d of %d trunks in %.1f x %.1f m after %d draws (saturated)",
            seed, achieved, count, size_x, size_y, draws,
        )
    else:
        logger.info("forest seed %d: placed %d trunks after %d draws", seed, achieved, draws)
    return Forest(
        bounds_m=Bounds(x_m=(0.0, float(size_x)), y_m=(0.0, float(size_y)), z_m=(0.0, z_max_m)),
        trunks=tuple(
            Trunk(x_m=x, y_m=y, radius_m=r, height_m=float(height_m))
            for x, y, r in zip(xs, ys, rs, strict=True)
        ),
    )


def paper_forest(
    seed: int = 0, *, clear_xy_m: Sequence[tuple[float, float]] = (), clear_radius_m: float = 1.0
) -> Forest:
    """The paper-like benchmark forest: 200 trunks, 20 × 20 m, ≥ 1 m centre spacing.

    Args:
        seed: Generator seed (planning.md's benchmark forest is seed 0).
        clear_xy_m: Keep-clear disc centres (x, y), world ENU, m.
        clear_radius_m: Keep-clear disc radius, m.

    Returns:
        The forest (radii 0.15-0.25 m, height 2 m, world box z in [0, 3] m).
    """
    return generate_forest(
        seed,
        PAPER_FOREST_COUNT,
        PAPER_FOREST_SIZE_M,
        PAPER_FOREST_RADIUS_RANGE_M,
        PAPER_FOREST_MIN_SPACING_M,
        clear_xy_m=clear_xy_m,
        clear_radius_m=clear_radius_m,
    )
