"""Where a mission's CPU goes: per process and per thread of the running stack, from ``/proc``.

Flies one ``canopy fly`` (a subprocess: the stack's processes are its descendants) and samples
``/proc/<pid>/task/<tid>/stat`` and ``status`` of every descendant every ``--period`` seconds
of wall time. A thread's share is the CPU time (user + system) it used between its first and
its last sample, over the sampled window; ``--skip`` seconds after the start are left out
(planning, take-off and the processes' start-up), so the window is the flown part. Context
switches (voluntary + involuntary) per second likewise. The machine's busy share of its
cores over the same window comes from ``/proc/stat``.

    python benchmarks/bench_mission_cpu.py [forest] [--seed 0] [--skip 6] [--period 1]
        [--out DIR] [-- extra canopy fly options, e.g. --lockstep bus]

Prints a table per process (cores, context switches/s) and the busiest threads, with the
flight's ``realtime_factor`` and ``wall_s`` from its report.json; ``--json`` the same as JSON.
Linux only.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CLOCK_TICKS_S = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
"""Kernel clock ticks per second (``utime``/``stime`` are in these)."""


@dataclass(frozen=True, slots=True)
class ThreadSample:
    """One thread at one instant: its process's name, its own name, CPU ticks, switches."""

    process: str
    comm: str
    cpu_ticks: int
    ctx_switches: int


def parse_task_stat(text: str) -> tuple[str, int, int]:
    """``/proc/<pid>/task/<tid>/stat`` → (comm, ppid, utime + stime in clock ticks).

    The name sits in parentheses and may itself hold spaces or parentheses: split at the last
    ``)``.
    """
    comm = text[text.index("(") + 1:text.rindex(")")]
    fields = text[text.rindex(")") + 2:].split()
    # fields[0] is the state (field 3 of proc(5)); ppid is field 4, utime 14, stime 15.
    return comm, int(fields[1]), int(fields[11]) + int(fields[12])


def parse_ctx_switches(status: str) -> int:
    """Voluntary + involuntary context switches from ``/proc/<pid>/task/<tid>/status``."""
    total = 0
    for line in status.splitlines():
        if line.startswith(("voluntary_ctxt_switches:", "nonvoluntary_ctxt_switches:")):
            total += int(line.split()[1])
    return total


def process_name(argv: Sequence[str]) -> str:
    """A readable name for a process from its argv: ``python -m onboard …`` → ``onboard``;
    ``…/canopy fly …`` → ``canopy fly`` (the hub); else the program's file name."""
    if not argv:
        return "?"
    args = list(argv)
    if Path(args[0]).name.startswith("python"):
        args = args[1:]  # a script run by its interpreter (the shebang's ``python canopy``)
        while args and args[0].startswith("-") and args[0] not in ("-m", "-c"):
            args = args[1:]  # interpreter options (``-B``, ``-u``)
        if len(args) >= 2 and args[0] in ("-m", "-c"):
            return args[1] if args[0] == "-m" else "python -c"
        if not args:
            return "python"
    prog = Path(args[0]).name
    return f"{prog} {args[1]}" if prog == "canopy" and len(args) >= 2 else prog


def _read(path: str) -> str | None:
    try:
        with open(path) as f:
            return f.read()
    except OSError:  # the thread or process ended between the listing and the read
        return None


def descendants(root_pid: int, proc: str = "/proc") -> set[int]:
    """``root_pid`` and every process below it (by ppid), as of now."""
    children: dict[int, list[int]] = defaultdict(list)
    for entry in os.listdir(proc):
        if not entry.isdigit():
            continue
        stat = _read(f"{proc}/{entry}/stat")
        if stat is None:
            continue
        children[parse_task_stat(stat)[1]].append(int(entry))
    found, todo = {root_pid}, [root_pid]
    while todo:
        for child in children.get(todo.pop(), ()):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def sample_threads(pids: Iterable[int], proc: str = "/proc") -> dict[int, ThreadSample]:
    """Every thread of ``pids`` now, by thread id."""
    out: dict[int, ThreadSample] = {}
    for pid in pids:
        cmdline = _read(f"{proc}/{pid}/cmdline")
        if cmdline is None:
            continue
        name = process_name([a for a in cmdline.split("\0") if a])
        try:
            tids = os.listdir(f"{proc}/{pid}/task")
        except OSError:
            continue
        for tid in tids:
            stat, status = _read(f"{proc}/{pid}/task/{tid}/stat"), \
                _read(f"{proc}/{pid}/task/{tid}/status")
            if stat is None or status is None:
                continue
            comm, _, ticks = parse_task_stat(stat)
            out[int(tid)] = ThreadSample(name, comm, ticks, parse_ctx_switches(status))
    return out


def machine_busy_ticks(proc: str = "/proc") -> tuple[int, int]:
    """(busy, total) clock ticks of all cores from ``/proc/stat``'s ``cpu`` line."""
    stat = _read(f"{proc}/stat") or ""
    values = [int(v) for v in stat.splitlines()[0].split()[1:]]
    idle = values[3] + (values[4] if len(values) > 4 else 0)  # idle + iowait
    return sum(values) - idle, sum(values)


def summarise(first: dict[int, ThreadSample], last: dict[int, ThreadSample],
              window_s: float, top: int = 12) -> dict[str, Any]:
    """Per process and per thread: cores (CPU s / window s) and context switches per s, over
    the threads seen at both ends of the window."""
    processes: dict[str, dict[str, float]] = defaultdict(lambda: {"cores": 0.0,
                                                                  "ctx_switches_s": 0.0})
    threads: list[dict[str, Any]] = []
    for tid, end in last.items():
        start = first.get(tid)
        if start is None:
            continue
        cores = (end.cpu_ticks - start.cpu_ticks) / CLOCK_TICKS_S / window_s
        switches = (end.ctx_switches - start.ctx_switches) / window_s
        processes[end.process]["cores"] += cores
        processes[end.process]["ctx_switches_s"] += switches
        threads.append({"process": end.process, "thread": end.comm, "cores": round(cores, 3),
                        "ctx_switches_s": round(switches)})
    threads.sort(key=lambda t: -t["cores"])
    ordered = dict(sorted(processes.items(), key=lambda kv: -kv[1]["cores"]))
    return {"window_s": round(window_s, 2),
            "processes": {p: {"cores": round(v["cores"], 3),
                              "ctx_switches_s": round(v["ctx_switches_s"])}
                          for p, v in ordered.items()},
            "total_cores": round(sum(v["cores"] for v in ordered.values()), 3),
            "threads": threads[:top]}


@dataclass(slots=True)
class Window:
    """The sampled window of a flight: its first sample and, per thread, its last reading.

    The window is open while every process of its first sample still runs; the first sample
    with one of them gone (the stack's shutdown) closes it. Idle worker threads do end
    mid-flight (the async runtime's blocking pool lets them go), so the thread count is no
    guide; a thread that ended keeps its last reading.
    """

    first: dict[int, ThreadSample] = field(default_factory=dict)
    last: dict[int, ThreadSample] = field(default_factory=dict)
    first_pids: frozenset[int] = frozenset()
    t_first: float = 0.0
    t_last: float = 0.0
    busy_first: tuple[int, int] = (0, 0)
    busy_last: tuple[int, int] = (0, 0)
    closed: bool = False

    def add(self, pids: Iterable[int], threads: dict[int, ThreadSample], stamp_s: float,
            busy: tuple[int, int]) -> bool:
        """Take one sample (processes, their threads, monotonic s, machine ticks); False once
        the window has closed."""
        pids = frozenset(pids)
        if self.closed:
            return False
        if not self.first:
            self.first, self.first_pids = dict(threads), pids
            self.t_first, self.busy_first = stamp_s, busy
        elif self.first_pids <= pids:
            self.last.update(threads)
            self.t_last, self.busy_last = stamp_s, busy
        else:
            self.closed = True
        return not self.closed


def measure(target: str, *, seed: int, skip_s: float, period_s: float, out_dir: Path,
            extra: Sequence[str] = ()) -> dict[str, Any]:
    """Fly ``target`` with ``canopy fly`` and sample its processes; the summary and report."""
    canopy = Path(sys.executable).with_name("canopy")
    argv = [str(canopy), "fly", target, "--seed", str(seed), "--out", str(out_dir), *extra]
    fly = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    window = Window()
    try:
        time.sleep(skip_s)
        while fly.poll() is None:
            pids = descendants(fly.pid)
            if not window.add(pids, sample_threads(pids), time.monotonic(),
                              machine_busy_ticks()):
                break
            time.sleep(period_s)
    finally:
        fly.wait()
    if not window.last:
        raise RuntimeError(f"the flight ended before two samples ({' '.join(argv)})")
    summary = summarise(window.first, window.last, window.t_last - window.t_first)
    (busy0, total0), (busy1, total1) = window.busy_first, window.busy_last
    summary["machine_busy_cores"] = round(
        (busy1 - busy0) / max(total1 - total0, 1) * (os.cpu_count() or 1), 3)
    report_path = out_dir / "report.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else {}
    summary["flight"] = {k: report.get(k) for k in
                         ("completed", "realtime_factor", "wall_s", "duration_sim_s",
                          "tracking_err_rmse_m", "git_rev")}
    summary["command"] = " ".join(["canopy", "fly", target, "--seed", str(seed), *extra])
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("target", nargs="?", default="forest", help="scenario or mission file")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip", type=float, default=6.0,
                        help="wall s after the start left out of the window")
    parser.add_argument("--period", type=float, default=1.0, help="sampling period, wall s")
    parser.add_argument("--out", type=Path, default=None, help="the flight's folder")
    parser.add_argument("--json", action="store_true", help="print JSON only")
    args, extra = parser.parse_known_args(argv)
    extra = [a for a in extra if a != "--"]
    with tempfile.TemporaryDirectory(prefix="canopy-mission-cpu-") as tmp:
        out_dir = args.out if args.out is not None else Path(tmp) / "flight"
        result = measure(args.target, seed=args.seed, skip_s=args.skip, period_s=args.period,
                         out_dir=out_dir, extra=extra)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    flight = result["flight"]
    print(f"{result['command']}: realtime_factor {flight['realtime_factor']}, "
          f"wall_s {flight['wall_s']}; window {result['window_s']} s; processes "
          f"{result['total_cores']} cores, machine {result['machine_busy_cores']} cores busy")
    print(f"  {'process':<24}{'cores':>7}{'switches/s':>12}")
    for name, v in result["processes"].items():
        print(f"  {name:<24}{v['cores']:7.2f}{v['ctx_switches_s']:12d}")
    print(f"  busiest threads: {'thread':<16}{'cores':>7}{'switches/s':>12}")
    for t in result["threads"]:
        print(f"  {t['process']:<24}{t['thread']:<16}{t['cores']:7.2f}"
              f"{t['ctx_switches_s']:12d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
