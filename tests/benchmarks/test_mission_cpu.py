"""benchmarks/bench_mission_cpu.py reads /proc right and sums a window per process."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable
from types import ModuleType

import pytest

pytestmark = pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="Linux /proc")


@pytest.fixture
def cpu(benchmark_script: Callable[[str], ModuleType]) -> ModuleType:
    return benchmark_script("bench_mission_cpu")


def test_that_a_stat_line_is_split_at_the_last_parenthesis(cpu: ModuleType) -> None:
    # A thread name with a space and a parenthesis; utime 1200, stime 34 (fields 14 and 15).
    line = ("4242 (rx (1) x) S 17 4242 4242 0 -1 4194560 100 0 0 0 1200 34 0 0 20 0 9 0 "
            "55 1000 10 18446744073709551615")
    assert cpu.parse_task_stat(line) == ("rx (1) x", 17, 1234)


def test_that_both_kinds_of_context_switch_are_counted(cpu: ModuleType) -> None:
    status = "Name:\tpython\nvoluntary_ctxt_switches:\t120\nnonvoluntary_ctxt_switches:\t7\n"
    assert cpu.parse_ctx_switches(status) == 127


@pytest.mark.parametrize(("argv", "name"), [
    (["/v/bin/python", "-m", "onboard", "--vehicle-id", "cf1"], "onboard"),
    (["/v/bin/python", "/v/bin/canopy", "fly", "forest"], "canopy fly"),
    (["/usr/bin/python3.11", "-B", "-c", "from multiprocessing import x"], "python -c"),
    (["/usr/bin/sleep", "3"], "sleep"),
])
def test_that_processes_are_named_by_what_they_run(cpu: ModuleType, argv: list[str],
                                                   name: str) -> None:
    assert cpu.process_name(argv) == name


def test_that_a_busy_child_and_thread_are_found_and_measured(cpu: ModuleType) -> None:
    """A real child that spins for the window shows ~1 core; an idle one ~0."""
    spin = "import time\nend = time.monotonic() + 2\nwhile time.monotonic() < end: pass\n"
    busy = subprocess.Popen([sys.executable, "-c", spin])
    idle = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(2)"])
    try:
        time.sleep(0.3)
        pids = cpu.descendants(os.getpid())
        assert {busy.pid, idle.pid} <= pids
        first = cpu.sample_threads([busy.pid, idle.pid])
        t0 = time.monotonic()
        time.sleep(1.0)
        last = cpu.sample_threads([busy.pid, idle.pid])
        summary = cpu.summarise(first, last, time.monotonic() - t0)
    finally:
        busy.wait()
        idle.wait()
    procs = summary["processes"]
    assert procs["python -c"]["cores"] > 0.3  # both are "python -c": the busy one's share
    assert summary["threads"][0]["cores"] > 0.3
    assert min(t["cores"] for t in summary["threads"]) < 0.05  # the sleeper
    busy_ticks, total_ticks = cpu.machine_busy_ticks()
    assert 0 < busy_ticks < total_ticks


def test_that_the_window_outlives_an_ended_thread_and_closes_with_a_process(
        cpu: ModuleType) -> None:
    """A worker thread that ends mid-flight keeps its last reading and does not close the
    window; a process of the first sample that is gone does (the stack's shutdown)."""
    def sample(process: str, ticks: int) -> object:
        return cpu.ThreadSample(process, "python", ticks, 10 * ticks)

    window = cpu.Window()
    assert window.add({1, 2}, {11: sample("onboard", 0), 12: sample("onboard", 5),
                               21: sample("sim", 0)}, 0.0, (0, 0))
    assert window.add({1, 2, 3}, {11: sample("onboard", 100), 12: sample("onboard", 6),
                                  21: sample("sim", 50), 31: sample("late", 9)}, 1.0, (150, 200))
    # Thread 12 ended; both processes still run: the window goes on.
    assert window.add({1, 2, 3}, {11: sample("onboard", 200), 21: sample("sim", 100)},
                      2.0, (300, 400))
    # Process 2 is gone: closed, and this sample is not taken.
    assert not window.add({1}, {11: sample("onboard", 999)}, 3.0, (900, 1000))
    assert not window.add({1, 2}, {11: sample("onboard", 999)}, 4.0, (900, 1000))
    assert (window.t_first, window.t_last) == (0.0, 2.0)
    assert window.busy_last == (300, 400)
    assert window.last[12].cpu_ticks == 6 and window.last[11].cpu_ticks == 200
    summary = cpu.summarise(window.first, window.last, window.t_last - window.t_first)
    hz = cpu.CLOCK_TICKS_S
    assert summary["processes"]["onboard"]["cores"] == pytest.approx(201 / hz / 2, abs=1e-3)
    assert summary["processes"]["sim"]["cores"] == pytest.approx(100 / hz / 2, abs=1e-3)
    assert "late" not in summary["processes"]  # not in the first sample: no start reading
