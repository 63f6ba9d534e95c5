"""`canopy campaign` end to end: a tiny campaign on the local pool, killed (SIGKILL) midway and
resumed without re-flying its finished run; the same runs on a local Ray instance give the same
per-run results (exact verdicts and counts, continuous metrics within the band of
:func:`canopy.campaign.metrics_agree`)."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from canopy.campaign import (
    EXACT_KEYS,
    campaign_grid,
    compare_runs,
    finished_report,
    load_campaign,
    read_results,
)

pytestmark = pytest.mark.system

# The shortest flight there is: take off, one view pose 0.8 m ahead, land (~15 s of flight).
HOP = Path(__file__).resolve().parents[2] / "benchmarks" / "campaign" / "hop.toml"


def _campaign_file(folder: Path, out: Path) -> Path:
    """The hop × 2 seeds at --speed 2: half the campaign default, so that each flight's stack
    has CPU to spare on a 2-core machine whatever else runs (a starved ground station's
    setpoints arrive after their time, and the runs compared would differ by the load)."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "campaign.toml"
    path.write_text(f"""
[campaign]
scenarios = ["{HOP}"]
controllers = ["pid"]
seeds = [0, 1]
speed = 2.0
timeout_s = 240.0
out = "{out}"
""")
    return path


def _campaign(path: Path, *args: str, env: dict[str, str]) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "canopy", "campaign", str(path), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, start_new_session=True)


def _wait_for(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


@dataclass
class PoolRun:
    path: Path
    out: Path
    first_output: str
    resumed_output: str
    first_stat: tuple[int, int]
    first_stat_after: tuple[int, int]


@pytest.fixture(scope="module")
def pool_run(tmp_path_factory: pytest.TempPathFactory) -> PoolRun:
    """The campaign on one local worker: SIGKILL once the second run's stack is up, then run
    again (the second run's orphaned flight lands on its own: PR_SET_PDEATHSIG)."""
    folder = tmp_path_factory.mktemp("campaign")
    out = folder / "pool"
    path = _campaign_file(folder, out)
    env = {**os.environ, "XDG_STATE_HOME": str(folder / "xdg-state")}
    first, second = campaign_grid(load_campaign(path))
    first_dir, second_dir = (out / "runs" / r.run_id for r in (first, second))
    proc = _campaign(path, "--workers", "1", env=env)
    try:
        _wait_for(lambda: finished_report(first_dir, first) is not None, 240, "the first run")
        _wait_for((second_dir / "logs").is_dir, 120, "the second run's stack")
        stat = (first_dir / "report.json").stat()
        # kill -9 the campaign alone: its flight gets SIGTERM from the kernel and lands on its
        # own; the run again waits for that flight to end (the run's lock) before flying it.
        os.kill(proc.pid, signal.SIGKILL)
        first_output = proc.communicate(timeout=30)[0]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    resumed = _campaign(path, "--workers", "1", env=env)
    resumed_output = resumed.communicate(timeout=300)[0]
    assert resumed.returncode == 0, resumed_output
    after = (first_dir / "report.json").stat()
    return PoolRun(path=path, out=out, first_output=first_output, resumed_output=resumed_output,
                   first_stat=(stat.st_ino, stat.st_mtime_ns),
                   first_stat_after=(after.st_ino, after.st_mtime_ns))


def test_that_a_campaign_killed_midway_resumes_without_re_flying_finished_runs(
        pool_run: PoolRun) -> None:
    print(pool_run.first_output, pool_run.resumed_output)
    assert "2 runs, 0 finished earlier, 2 to fly" in pool_run.first_output
    assert "2 runs, 1 finished earlier, 1 to fly" in pool_run.resumed_output
    assert pool_run.first_stat_after == pool_run.first_stat  # the finished run's report kept
    rows = read_results(pool_run.out)
    assert [r["seed"] for r in rows] == [0, 1]
    assert all(r["passed"] and r["collisions"] == 0 for r in rows), rows
    assert (pool_run.out / "metrics.png").is_file()
    summary = (pool_run.out / "summary.md").read_text()
    assert "| hop | paper | pid | – | 2 | 2/2 (100 %) |" in summary


@pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                    reason="Ray is not installed (pip install 'canopy-sil[ray]'): the Ray "
                           "campaign is not tested")
def test_that_the_same_seeds_on_a_local_ray_instance_give_the_same_per_run_results(
        pool_run: PoolRun) -> None:
    out = pool_run.out.parent / "ray"
    env = {**os.environ, "XDG_STATE_HOME": str(pool_run.out.parent / "xdg-state")}
    # One flight at a time, as the pool fixture flew them: what is compared is where a run
    # flies (a Ray task, a pool process), not how loaded the machine is. Two flights at once on
    # this 2-core machine fly measurably differently (a CI run: view-pose p95 0.022 vs
    # 0.027 m), because setpoints then reach the autopilot later in sim time (README, "Load").
    proc = _campaign(pool_run.path, "--ray", "local", "--workers", "1", "--out", str(out),
                     env=env)
    try:
        output = proc.communicate(timeout=400)[0]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, output
    assert "2 to fly on Ray at local" in output
    pool, ray = read_results(pool_run.out), read_results(out)
    assert len(ray) == 2
    for a, b in zip(pool, ray, strict=True):
        print({k: (a[k], b[k]) for k in (*EXACT_KEYS, "tracking_err_rmse_m",
                                          "view_pose_err_m", "duration_sim_s")})
    assert compare_runs(pool, ray) == []
