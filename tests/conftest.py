"""Shared fixtures: private loopback Zenoh endpoints and key namespaces per test."""

from __future__ import annotations

import os
import sys
import uuid
from collections.abc import Callable

import pytest

from protocol.session import free_loopback_port


@pytest.fixture(autouse=True)
def _private_state_home(tmp_path_factory: pytest.TempPathFactory,
                        monkeypatch: pytest.MonkeyPatch) -> None:
    """Every process a test starts keeps its state (``$XDG_STATE_HOME/canopy``) in a temporary
    folder of the test session, never in the user's ``~/.local/state``."""
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path_factory.getbasetemp() / "xdg-state"))


@pytest.fixture
def zenoh_endpoint() -> str:
    """A fresh loopback endpoint, so parallel test runs never meet."""
    return f"tcp/127.0.0.1:{free_loopback_port()}"


@pytest.fixture
def namespace() -> str:
    """A key namespace unique to this test."""
    return f"t{os.getpid()}{uuid.uuid4().hex[:8]}"


@pytest.fixture
def free_port() -> Callable[[], int]:
    """A factory of free loopback TCP/UDP port numbers."""
    return free_loopback_port


_EXIT_STATUS: list[int] = []


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Remember the exit status for :func:`pytest_unconfigure`."""
    _EXIT_STATUS.append(int(exitstatus))


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config: pytest.Config) -> None:
    """Leave without running interpreter finalisers once pytest has reported.

    OMPL's nanobind bindings print hundreds of "leaked ..." lines at interpreter exit, after
    pytest's summary; exiting here keeps the summary the last thing printed. Every test
    closes its own sessions and processes, so nothing is lost.
    """
    if _EXIT_STATUS:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_EXIT_STATUS[-1])
