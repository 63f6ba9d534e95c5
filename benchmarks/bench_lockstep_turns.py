"""The lockstep's two turns without transport: what each process computes per control step.

One process runs, for each step, what ``sim_bridge`` does between a motor command and its
next state (physics step, odometry and truth encoded, the command decoded) and what
``onboard`` does between a state and its answer (state decoded, ``Autopilot.update`` with the
controller, the motor command encoded, the MAVLink endpoint's tick), the vehicle armed and
hovering at 1 m under ``paper``. The lockstep's step is these two turns plus one round trip
of the transport (``benchmarks/bench_zenoh_transport.py``).

    python benchmarks/bench_lockstep_turns.py [--steps 10000] [--controller rl|pid]

Prints the median and mean µs of each part and the two turns' totals (means) as JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Sequence

from onboard.__main__ import CONTROLLERS
from onboard.autopilot import Arm, Autopilot, Takeoff
from onboard.mavlink import MavlinkEndpoint
from onboard.node import _motor_command
from protocol.airframe import CRAZYFLIE_21
from protocol.codec import decode_motor_command, decode_vehicle_state, encode
from protocol.conditions import load_conditions
from sim_bridge.node import truth_with_link_counters
from sim_bridge.physics import SimConfig, VehicleSim

PARTS = ("sim_step", "sim_encode", "sim_decode_command", "onboard_decode_state",
         "onboard_update", "onboard_encode_command", "onboard_mavlink_tick")
SIM_PARTS = ("sim_step", "sim_encode", "sim_decode_command")

WARM_UP_STEPS = 2000
"""Steps flown before timing: take-off to 1 m and settling."""


def measure(steps: int, controller: str) -> tuple[dict[str, dict[str, float]], float]:
    """Median and mean µs per part over ``steps`` steps after the warm-up, and the height
    above its start the vehicle ended at, m."""
    conditions = load_conditions("paper")
    sim = VehicleSim(params=conditions.airframe.apply(CRAZYFLIE_21),
                     config=SimConfig(noise=conditions.noise, wind=conditions.wind, seed=0))
    start_z_m = sim.rest_height_m
    sim.reset((0.0, 0.0, start_z_m), 0.0)
    primary, fallback = CONTROLLERS[controller](None)
    autopilot = Autopilot(primary, fallback)
    endpoint = MavlinkEndpoint(autopilot, t_wall_s=time.time())
    state = sim.state()
    autopilot.update(state, state.t_sim_s)
    for command in (Arm(), Takeoff(1.0)):
        ack = autopilot.handle_command(command, state.t_sim_s)
        if not ack.accepted:
            raise RuntimeError(f"{command} refused: {ack.reason}")
    clock = time.perf_counter_ns
    samples: dict[str, list[float]] = {part: [] for part in PARTS}
    rpm: tuple[float, ...] = (0.0,) * 4
    for k in range(WARM_UP_STEPS + steps):
        t0 = clock()
        odometry = sim.step(rpm)
        t1 = clock()
        truth = truth_with_link_counters(sim.last_truth, odometry)
        payload = encode(odometry)
        encode(truth)  # type: ignore[arg-type]
        t2 = clock()
        received = decode_vehicle_state(payload)
        t3 = clock()
        tick = autopilot.update(received, received.t_sim_s)
        t4 = clock()
        answer = encode(_motor_command(received, tick, autopilot.using_fallback))
        t5 = clock()
        endpoint.on_tick(received, tick, time.time())
        t6 = clock()
        rpm = decode_motor_command(answer).motor_rpm
        t7 = clock()
        if k >= WARM_UP_STEPS:
            for part, ns in zip(PARTS, (t1 - t0, t2 - t1, t7 - t6, t3 - t2, t4 - t3, t5 - t4,
                                        t6 - t5), strict=True):
                samples[part].append(ns / 1000)
    sim.close()
    return ({part: {"median_us": round(statistics.median(v), 2),
                    "mean_us": round(statistics.fmean(v), 2)} for part, v in samples.items()},
            odometry.pos_world_m[2] - start_z_m)


def main(argv: Sequence[str] | None = None) -> int:
    """Measure and print the table as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--controller", choices=sorted(CONTROLLERS), default="rl")
    ns = parser.parse_args(argv)
    parts, height_m = measure(ns.steps, ns.controller)
    totals = {"sim_turn_mean_us": round(sum(parts[p]["mean_us"] for p in SIM_PARTS), 1),
              "onboard_turn_mean_us": round(sum(v["mean_us"] for p, v in parts.items()
                                                if p not in SIM_PARTS), 1)}
    print(json.dumps({"controller": ns.controller, "steps": ns.steps, "parts": parts,
                      **totals, "final_height_above_start_m": round(height_m, 3)}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
