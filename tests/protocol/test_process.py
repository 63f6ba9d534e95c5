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
