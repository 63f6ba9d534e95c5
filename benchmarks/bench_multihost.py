"""Is the vehicle's lockstep slowed by the link to the ground? (root; README "Across two hosts")

``python benchmarks/bench_multihost.py [--delay-ms 20] [--loss 0.01] [--rounds 2]``: the
vehicle side (``canopy up --processes sim_bridge,onboard --speed max``, PID, on the ground)
in one network namespace, alone, then with the ground side linked from a second namespace
over a link with that delay and loss (the two-host test's :func:`two_hosts`), alternately.
Prints the vehicle's lockstep rate (sim s per wall s, and steps/s) over the last status
period of each run, and the wire's frame counts.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import signal
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
STATUS = re.compile(r"vehicle\s+step (\d+)\s+sim ([\d.]+) s in ([\d.]+) s wall")


def _test_module() -> ModuleType:
    """tests/system/test_multihost.py, imported by path (its namespaces and stack driver)."""
    path = ROOT / "tests" / "system" / "test_multihost.py"
    spec = importlib.util.spec_from_file_location("test_multihost", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["test_multihost"] = module
    spec.loader.exec_module(module)
    return module


def _run(stack: Any, linked: bool, duration_s: float) -> tuple[float, float]:
    """One run: (sim s per wall s, steps/s) over its last status period."""
    for side in ("vehicle", "ground") if linked else ("vehicle",):
        stack.up(side, extra=("--speed", "max", "--status-period", "5", "--duration",
                              str(duration_s)))
    codes = {side: proc.wait(timeout=duration_s + 120) for side, proc in stack.procs.items()}
    text = stack.log("vehicle")
    found = [tuple(map(float, m.groups())) for m in STATUS.finditer(text)]
    if any(codes.values()) or len(found) < 2:
        raise RuntimeError(f"run failed ({codes}):\n{text[-2000:]}")
    (s0, t0, w0), (s1, t1, w1) = found[-3], found[-2]  # the last full period before shutdown
    stack.procs.clear()
    for log in stack.tmp.glob("up-*.log"):
        log.unlink()
    return (t1 - t0) / (w1 - w0), (s1 - s0) / (w1 - w0)


def main() -> None:
    """Command line (see the module doc)."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--delay-ms", type=float, default=20.0)
    parser.add_argument("--loss", type=float, default=0.01)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--duration", type=float, default=22.0)
    args = parser.parse_args()
    mod = _test_module()
    with tempfile.TemporaryDirectory() as tmp, \
            mod.two_hosts(Path(tmp), delay_ms=args.delay_ms, loss=args.loss) as hosts:
        stack = mod.TwoHostStack(hosts, Path(tmp), f"bench{int(time.time())}")
        print(f"link: {hosts.link}, {args.delay_ms} ms, loss {args.loss:.1%} each way")
        try:
            for _ in range(args.rounds):
                for linked in (False, True):
                    rate, steps = _run(stack, linked, args.duration)
                    print(f"{'with the ground side linked' if linked else 'vehicle side alone':<28}"
                          f" {rate:5.2f} x real time  {steps:6.0f} steps/s", flush=True)
        finally:
            for proc in stack.procs.values():
                proc.send_signal(signal.SIGTERM)
        if hosts.wire_log is not None:
            print("wire:", hosts.wire_log.read_text().splitlines()[-1])


if __name__ == "__main__":
    main()
