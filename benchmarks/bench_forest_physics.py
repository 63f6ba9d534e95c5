"""What the forest costs the physics step: one PyBullet body per trunk against grouped trunks.

PyBullet makes a static body a multibody with a fixed base unless told otherwise, and steps
every multibody each substep. This times a 2 ms substep of a bare PyBullet world (the ground,
a 27 g box held up by a constant force, and the trunks of a forest) for each way of adding the
trunks, in one run:

- ``none``: no trunks (the floor);
- ``per_trunk``: one default (multibody) static body per trunk — canopy's world before
  grouping;
- ``per_trunk_maximal``: one maximal-coordinates rigid body per trunk;
- ``grouped``: :func:`sim_bridge.physics.trunk_groups` — at most
  :data:`~sim_bridge.physics.TRUNKS_PER_BODY` cylinders per compound-shape rigid body, as
  :class:`~sim_bridge.physics.VehicleSim` builds its world now;

then canopy's own :class:`~sim_bridge.physics.VehicleSim` control step (five substeps, the
rotor model, contacts, the state) without and with the forest.

    python benchmarks/bench_forest_physics.py [--forest FILE.toml] [--substeps 10000]

Prints µs per substep (best of ``--repeats``) and each mode's ratio to ``per_trunk``, as JSON.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

import pybullet

from protocol.airframe import CRAZYFLIE_21
from protocol.forest import Forest, load_forest
from sim_bridge.params import PHYSICS_DT_S
from sim_bridge.physics import VehicleSim, trunk_groups

MODES = ("none", "per_trunk", "per_trunk_maximal", "grouped")
DEFAULT_FOREST = Path(__file__).resolve().parents[1] / "canopy" / "scenarios" / "paper_forest.toml"


def _world(mode: str, forest: Forest) -> tuple[int, int]:
    """A DIRECT world with the trunks added the ``mode`` way; (client id, the box's body id)."""
    cid = pybullet.connect(pybullet.DIRECT)
    pybullet.setGravity(0, 0, -CRAZYFLIE_21.gravity_m_s2, physicsClientId=cid)
    pybullet.setPhysicsEngineParameter(fixedTimeStep=PHYSICS_DT_S, numSubSteps=1,
                                       deterministicOverlappingPairs=1, physicsClientId=cid)
    plane = pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=cid)
    pybullet.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=plane, physicsClientId=cid)
    trunks = forest.trunks
    if mode in ("per_trunk", "per_trunk_maximal"):
        for t in trunks:
            shape = pybullet.createCollisionShape(pybullet.GEOM_CYLINDER, radius=t.radius_m,
                                                  height=t.height_m, physicsClientId=cid)
            pybullet.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape,
                                     basePosition=[t.x_m, t.y_m, t.height_m / 2],
                                     useMaximalCoordinates=mode == "per_trunk_maximal",
                                     physicsClientId=cid)
    elif mode == "grouped":
        for group in trunk_groups([(t.x_m, t.y_m) for t in trunks]):
            members = [trunks[i] for i in group]
            shape = pybullet.createCollisionShapeArray(
                [pybullet.GEOM_CYLINDER] * len(members),
                radii=[t.radius_m for t in members], lengths=[t.height_m for t in members],
                collisionFramePositions=[[t.x_m, t.y_m, t.height_m / 2] for t in members],
                physicsClientId=cid)
            pybullet.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape,
                                     useMaximalCoordinates=True, physicsClientId=cid)
    box = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=[0.05, 0.05, 0.015],
                                        physicsClientId=cid)
    start = forest.trunks[0] if forest.trunks else None
    where = [start.x_m + 0.5, start.y_m, 1.0] if start is not None else [0.0, 0.0, 1.0]
    body = pybullet.createMultiBody(baseMass=CRAZYFLIE_21.mass_kg, baseCollisionShapeIndex=box,
                                    basePosition=where, physicsClientId=cid)
    return cid, body


def substep_us(mode: str, forest: Forest, substeps: int) -> float:
    """µs per substep of the bare world of ``mode``."""
    cid, body = _world(mode, forest)
    lift = [0.0, 0.0, CRAZYFLIE_21.mass_kg * CRAZYFLIE_21.gravity_m_s2]
    try:
        def run(n: int) -> None:
            for _ in range(n):
                pybullet.applyExternalForce(body, -1, lift, [0, 0, 0], pybullet.LINK_FRAME,
                                            physicsClientId=cid)
                pybullet.stepSimulation(physicsClientId=cid)

        run(500)
        start = time.perf_counter()
        run(substeps)
        return 1e6 * (time.perf_counter() - start) / substeps
    finally:
        pybullet.disconnect(physicsClientId=cid)


def vehicle_step_us(forest: Forest | None, steps: int) -> float:
    """µs per control step of :class:`VehicleSim` hovering at a constant command."""
    sim = VehicleSim(forest=forest)
    hover = (CRAZYFLIE_21.hover_rpm,) * 4
    first = forest.trunks[0] if forest is not None and forest.trunks else None
    x, y = (first.x_m + 0.5, first.y_m) if first is not None else (0.0, 0.0)
    try:
        sim.reset((x, y, 1.0), motor_rpm=hover)
        for _ in range(100):
            sim.step(hover)
        start = time.perf_counter()
        for _ in range(steps):
            sim.step(hover)
        return 1e6 * (time.perf_counter() - start) / steps
    finally:
        sim.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Time every mode ``--repeats`` times, interleaved, and print the table as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--forest", type=Path, default=DEFAULT_FOREST)
    parser.add_argument("--substeps", type=int, default=10000)
    parser.add_argument("--repeats", type=int, default=3)
    ns = parser.parse_args(argv)
    forest = load_forest(ns.forest)
    runs: dict[str, list[float]] = {m: [] for m in (*MODES, "vehicle_sim", "vehicle_sim_forest")}
    for _ in range(ns.repeats):
        for mode in MODES:
            runs[mode].append(substep_us(mode, forest, ns.substeps))
        runs["vehicle_sim"].append(vehicle_step_us(None, ns.substeps // 5))
        runs["vehicle_sim_forest"].append(vehicle_step_us(forest, ns.substeps // 5))
    best = {m: min(v) for m, v in runs.items()}
    print(json.dumps({
        "forest": str(ns.forest), "trunks": len(forest.trunks),
        "substep_us": {m: round(best[m], 2) for m in MODES},
        "ratio_to_per_trunk": {m: round(best[m] / best["per_trunk"], 3) for m in MODES},
        "vehicle_sim_control_step_us": {"no forest": round(best["vehicle_sim"], 1),
                                        "forest": round(best["vehicle_sim_forest"], 1)},
        "runs": {m: [round(x, 2) for x in v] for m, v in runs.items()},
    }, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
