"""The process shells' shared exit: nothing said is lost, the status is kept."""

from __future__ import annotations

import os
import subprocess
import sys

_CHILD = """
import logging, sys
from protocol.process import exit_process, setup_logging
setup_logging("info", "t")
logging.getLogger("t").info("the last log line")
sys.stdout.write("buffered, not yet flushed")  # no newline: still in the buffer
exit_process(3)
"""


def test_that_exit_process_flushes_logging_and_stdout_and_keeps_the_exit_status() -> None:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}  # stdout buffered
    done = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                          check=False, timeout=60, env=env)
    assert done.returncode == 3
    assert done.stdout == "buffered, not yet flushed"
    assert "the last log line" in done.stderr


_NICE_CHILD = """
import os, threading
from protocol.process import die_with_supervisor
die_with_supervisor()
seen = []
t = threading.Thread(target=lambda: seen.append(os.nice(0)))  # a thread started after it
t.start(); t.join()
print(os.nice(0), seen[0])
"""


def _nice_child(request: str) -> tuple[subprocess.CompletedProcess[str], int]:
    """Run the child script as the supervisor's child asking ``CANOPY_NICE=request``; its
    output and the nice value it started from."""
    env = dict(os.environ, CANOPY_SUPERVISOR_PID=str(os.getpid()), CANOPY_NICE=request)
    done = subprocess.run([sys.executable, "-c", _NICE_CHILD], capture_output=True, text=True,
                          check=False, timeout=60, env=env)
    assert done.returncode == 0, done.stderr
    return done, os.nice(0)


def test_that_a_child_of_the_supervisor_takes_the_priority_it_is_asked_for() -> None:
    done, base = _nice_child("3")
    assert done.stdout.split() == [str(min(base + 3, 19))] * 2  # the process and its threads


def test_that_a_bad_priority_request_is_ignored_with_a_warning() -> None:
    done, base = _nice_child("high")
    assert done.stdout.split() == [str(base)] * 2
    assert "CANOPY_NICE='high' is not an integer: ignored" in done.stderr
