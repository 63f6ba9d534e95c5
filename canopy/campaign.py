"""``canopy campaign FILE.toml``: many flights over a grid of inputs, in parallel, resumable.

A campaign file has one ``[campaign]`` table::

    [campaign]
    name = "wind-study"                   # optional (default: the file's stem)
    scenarios = ["circle", "scan"]        # shipped scenarios or mission files (relative to
                                          # this file)
    conditions = ["paper", "breeze"]      # presets or conditions files (default ["paper"])
    controllers = ["rl", "pid"]           # default ["rl"]
    policies = ["paper_track"]            # the RL policies (default ["paper_track"]); a PID
                                          # run has no policy, so policies multiply rl only
    seeds = [0, 1, 2]                     # seeds of noise, gusts and the planner
    sample = 10                           # optional: a random subset of the grid, this many
    sample_seed = 0                       # the subset's seed (default 0): same file, same runs
    speed = 4.0                           # optional: a factor or "max" (default 4)
    timeout_s = 900.0                     # optional: wall-time bound per flight, s
    out = "runs/campaign-wind-study"      # optional (default runs/campaign-<name>, relative to
                                          # the working directory)

The grid is scenarios × conditions × (controller, policy) × seeds. Each run flies with
:func:`canopy.fly.fly_isolated` in a stack of its own (own Zenoh port, key namespace and
MAVLink UDP ports) in a fresh process (``spawn``) that gets SIGTERM if the campaign dies
(``PR_SET_PDEATHSIG``), so a killed campaign leaves no flight running. Runs go to a local
process pool (``--workers N``, default one per core) or to a Ray cluster (``--ray ADDRESS``;
``ray`` is the optional extra ``canopy-sil[ray]``; every node needs canopy installed, and the
out folder should be on a file system all nodes share, else the flight logs and figures stay
on the node that flew them while the reports come back to the driver).

The out folder holds ``campaign.json`` (the resolved grid), ``runs/<run id>/`` (a ``canopy
fly`` run folder each, plus ``run.json``: what it flew), ``results.parquet`` (one row per
finished run: its inputs, pass/fail, the headline metrics and the whole report as JSON),
``summary.md`` (per cell: pass rate, median and interquartile range of the headline metrics)
and ``metrics.png`` (the headline metrics' distributions per condition).

Resuming: SIGINT/SIGTERM lands every flight in progress (its report says interrupted); running
the same campaign again flies only the runs without a whole, uninterrupted report whose
``run.json`` matches. Exit codes: 0 every run of the grid finished (pass or fail: the summary
says), 1 some run left no report (see its ``fly.log``), 2 bad input, 130 interrupted.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import math
import multiprocessing
import os
import random
import re
import shutil
import signal
import sys
import time
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from protocol.errors import field_path

logger = logging.getLogger(__name__)

CONTROLLERS = ("rl", "pid")
DEFAULT_SPEED = 4.0
"""Default speed factor: as ``tests/system/test_fly.py`` flies (at ``max`` a wall-clock-paced
ground station can starve on a loaded machine, more so with flights in parallel)."""


class CampaignFileError(ValueError):
    """A campaign file that cannot be used; the message names the file and each bad field.

    Attributes:
        source: The file path.
        problems: One line per problem, ``"<field>: <what is wrong>"``.
    """

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = tuple(problems)
        lines = "\n  ".join(problems)
        super().__init__(f"invalid campaign {source}:\n  {lines}")


# ----------------------------------------------------------------------------- the file

_CONFIG = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class _CampaignTable(BaseModel):
    model_config = _CONFIG
    name: str | None = Field(default=None, min_length=1, pattern=r"^[A-Za-z0-9._-]+$")
    scenarios: list[str] = Field(min_length=1)
    conditions: list[str] = Field(default=["paper"], min_length=1)
    controllers: list[Literal["rl", "pid"]] = Field(default=["rl"], min_length=1)
    policies: list[str] = Field(default=["paper_track"], min_length=1)
    seeds: list[Annotated[int, Field(ge=0, le=2**31 - 2)]] = Field(min_length=1)
    sample: int | None = Field(default=None, ge=1)
    sample_seed: int = Field(default=0, ge=0)
    speed: Literal["max"] | Annotated[float, Field(gt=0.0, le=1000.0)] = DEFAULT_SPEED
    timeout_s: float = Field(default=900.0, gt=0.0)
    out: str | None = Field(default=None, min_length=1)


class _CampaignFile(BaseModel):
    model_config = _CONFIG
    campaign: _CampaignTable


_UNION_LABELS = ("float", "literal['max']", "constrained-float")
"""pydantic's union branch labels in an error location (no field of the file)."""


def _field(loc: Sequence[int | str]) -> str:
    return field_path(loc, _UNION_LABELS)


def _describe(error: dict[str, Any]) -> str:
    kind = error["type"]
    got = "" if kind == "missing" else f" (got {error.get('input')!r})"
    where = _field(error["loc"])
    if kind == "extra_forbidden":
        table = _CampaignTable if len(error["loc"]) > 1 else _CampaignFile
        return f"{where}: unknown key; allowed keys here: {', '.join(table.model_fields)}"
    if kind == "missing":
        return f"{where}: required field is missing"
    return f"{where}: {error['msg']}{got}"


@dataclass(frozen=True, slots=True)
class Campaign:
    """A validated campaign.

    Attributes:
        name: The campaign's name.
        scenarios: (label, target) per scenario: the mission's name and what
            :func:`canopy.fly.fly` gets (a shipped name or a mission file's absolute path).
        conditions: (label, target) per flight conditions (a preset or an absolute path).
        controllers: The controllers.
        policies: (label, target) per RL policy (a shipped name or an absolute path).
        seeds: The seeds.
        sample: Fly this many runs of the grid, chosen at random (None: all).
        sample_seed: Seed of that choice.
        speed: Speed factor (None: ``max``).
        timeout_s: Wall-time bound per flight, s.
        out_dir: The out folder.
    """

    name: str
    scenarios: tuple[tuple[str, str], ...]
    conditions: tuple[tuple[str, str], ...]
    controllers: tuple[str, ...]
    policies: tuple[tuple[str, str], ...]
    seeds: tuple[int, ...]
    sample: int | None
    sample_seed: int
    speed: float | None
    timeout_s: float
    out_dir: Path


def _duplicates(field: str, labels: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    problems = []
    for i, label in enumerate(labels):
        if label in seen:
            problems.append(f"campaign.{field}[{i}]: {label!r} again (also [{seen[label]}]); "
                            f"each must be named once")
        seen.setdefault(label, i)
    return problems


def loads_campaign(text: str, source: str = "<string>", base_dir: Path | None = None) -> Campaign:
    """Parse and validate a campaign from TOML text (files in it relative to ``base_dir``).

    Raises:
        CampaignFileError: Not TOML, an unknown or bad field, a scenario, conditions or policy
            that cannot be used, or a sample larger than the grid.
    """
    from canopy.scenarios import SCENARIOS
    from ground_station.mission import MissionFileError, load_mission
    from onboard.policy_files import policy_path
    from protocol.conditions import ConditionsFileError, load_conditions

    base = base_dir or Path.cwd()
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignFileError(source, [f"<toml>: not valid TOML: {exc}"]) from None
    try:
        table = _CampaignFile.model_validate(doc).campaign
    except ValidationError as exc:
        raise CampaignFileError(source, [_describe(dict(e)) for e in exc.errors()]) from None
    problems: list[str] = []
    scenarios: list[tuple[str, str]] = []
    for i, name in enumerate(table.scenarios):
        if name in SCENARIOS:
            scenarios.append((name, name))
            continue
        path = (base / name).resolve()
        if path.suffix != ".toml" or not path.is_file():
            problems.append(f"campaign.scenarios[{i}]: {name!r} is neither a shipped scenario "
                            f"({', '.join(SCENARIOS)}) nor a mission file")
            continue
        try:
            mission = load_mission(path)
        except MissionFileError as exc:
            problems.append(f"campaign.scenarios[{i}]: {exc}")
            continue
        scenarios.append((mission.name, str(path)))
    conditions: list[tuple[str, str]] = []
    for i, cond in enumerate(table.conditions):
        target = str((base / cond).resolve()) if cond.endswith(".toml") else cond
        try:
            conditions.append((load_conditions(target).name, target))
        except ConditionsFileError as exc:
            problems.append(f"campaign.conditions[{i}]: {exc}")
    policies: list[tuple[str, str]] = []
    for i, pol in enumerate(table.policies):
        try:
            path = policy_path(pol)
        except FileNotFoundError:
            try:
                path = policy_path(base / pol)
            except FileNotFoundError as exc:
                problems.append(f"campaign.policies[{i}]: {exc}")
                continue
        shipped = path.parent.name == "policies" and path.stem == pol
        policies.append((path.stem, pol if shipped else str(path.resolve())))
    problems += _duplicates("scenarios", [s for s, _ in scenarios])
    problems += _duplicates("conditions", [c for c, _ in conditions])
    problems += _duplicates("policies", [p for p, _ in policies])
    problems += _duplicates("controllers", list(table.controllers))
    problems += _duplicates("seeds", [str(s) for s in table.seeds])
    if problems:
        raise CampaignFileError(source, problems)
    name = table.name or (Path(source).stem if source != "<string>" else "campaign")
    campaign = Campaign(
        name=name, scenarios=tuple(scenarios), conditions=tuple(conditions),
        controllers=tuple(table.controllers), policies=tuple(policies), seeds=tuple(table.seeds),
        sample=table.sample, sample_seed=table.sample_seed,
        speed=None if table.speed == "max" else float(table.speed), timeout_s=table.timeout_s,
        out_dir=Path(table.out) if table.out else Path("runs") / f"campaign-{name}")
    size = len(full_grid(campaign))
    if table.sample is not None and table.sample > size:
        raise CampaignFileError(source, [f"campaign.sample: must be <= the grid's {size} runs "
                                         f"(got {table.sample})"])
    return campaign


def load_campaign(path: Path) -> Campaign:
    """Read and validate a campaign file (its scenarios, conditions, policies relative to it).

    Raises:
        CampaignFileError: Unreadable or invalid (see :func:`loads_campaign`).
    """
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CampaignFileError(str(path), [f"<file>: cannot be read: {exc}"]) from None
    return loads_campaign(text, str(path), path.resolve().parent)


# ----------------------------------------------------------------------------- the grid

@dataclass(frozen=True, slots=True)
class RunSpec:
    """One flight of a campaign: labels for the tables, targets for :func:`canopy.fly.fly`.

    ``policy``/``policy_target`` are None for a PID run (no policy flies).
    """

    scenario: str
    scenario_target: str
    conditions: str
    conditions_target: str
    controller: str
    policy: str | None
    policy_target: str | None
    seed: int

    @property
    def run_id(self) -> str:
        """The run's folder name: unique within a campaign, letters, digits, ``._-`` only."""
        parts = [self.scenario, self.conditions,
                 self.controller if self.policy is None else f"{self.controller}-{self.policy}",
                 f"s{self.seed}"]
        return "__".join(re.sub(r"[^A-Za-z0-9._-]", "_", p) for p in parts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (``run.json``, a pool or Ray task's argument)."""
        return asdict(self)


def full_grid(campaign: Campaign) -> list[RunSpec]:
    """Every run: scenarios × conditions × (controller, policy) × seeds, in that order."""
    pairs: list[tuple[str, str | None, str | None]] = []
    for controller in campaign.controllers:
        if controller == "rl":
            pairs += [(controller, label, target) for label, target in campaign.policies]
        else:
            pairs.append((controller, None, None))
    return [RunSpec(scenario=s, scenario_target=st, conditions=c, conditions_target=ct,
                    controller=k, policy=p, policy_target=pt, seed=seed)
            for s, st in campaign.scenarios for c, ct in campaign.conditions
            for k, p, pt in pairs for seed in campaign.seeds]


def campaign_grid(campaign: Campaign) -> list[RunSpec]:
    """The runs to fly: the full grid, or ``sample`` of them chosen with ``sample_seed`` (the
    same file always gives the same subset), in grid order."""
    grid = full_grid(campaign)
    if campaign.sample is None:
        return grid
    chosen = random.Random(campaign.sample_seed).sample(range(len(grid)), campaign.sample)
    return [grid[i] for i in sorted(chosen)]


# ----------------------------------------------------------------------------- resuming

RUN_FILE = "run.json"
"""What a run folder flew (:meth:`RunSpec.to_dict`), written before the flight."""


def finished_report(run_dir: Path, spec: RunSpec) -> dict[str, Any] | None:
    """The run's report if the run is finished, else None (it must be flown, again).

    Finished: ``run.json`` says this very run, and ``report.json`` is whole (valid JSON with
    every key of :data:`canopy.fly.REPORT_KEYS`; :func:`canopy.fly.write_report` writes it
    atomically) and neither the report of an interrupted flight nor of a stack that never flew
    (:data:`STACK_FAILURES`).
    """
    from canopy.fly import INTERRUPTED, REPORT_KEYS

    try:
        if json.loads((run_dir / RUN_FILE).read_text()) != spec.to_dict():
            return None
        report = json.loads((run_dir / "report.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(report, dict) or not set(REPORT_KEYS) <= set(report):
        return None
    if report["failure"] == INTERRUPTED or str(report["failure"]).startswith(STACK_FAILURES):
        return None
    return report


STACK_FAILURES = ("the stack did not come up", "the stack cannot run")
"""How :func:`canopy.fly.fly`'s ``failure`` begins when the stack never flew (it did not come
up in time on a loaded machine, or a process could not run as configured): such a run says
nothing of the flight, so a resumed campaign flies it again."""


def _read_report(run_dir: Path) -> dict[str, Any] | None:
    """``report.json`` as it is (None: absent or not JSON), whether finished or not."""
    try:
        report = json.loads((run_dir / "report.json").read_text())
    except (OSError, ValueError):
        return None
    return report if isinstance(report, dict) else None


def passed(report: dict[str, Any]) -> bool:
    """A run passes when it completed and its runtime-assurance backup never flew (the rule of
    ``canopy bench``)."""
    return bool(report.get("completed")) and not report.get("fallback_engaged")


# ----------------------------------------------------------------------------- one flight

@dataclass(frozen=True, slots=True)
class FlightOptions:
    """How each run flies: speed factor (None: ``max``) and wall-time bound, s."""

    speed: float | None
    timeout_s: float


def _run_lock_path(run_dir: Path) -> Path:
    return run_dir.with_name(f".{run_dir.name}.lock")


def _flight_child(spec: dict[str, Any], run_dir: str, options: FlightOptions,
                  parent_pid: int) -> None:
    """A fresh process's body: fly one run (its log in ``<run_dir>/fly.log``); exit code as
    ``canopy fly``'s. It holds the run's lock while it lives (see :func:`start_flight`)."""
    from protocol.process import die_with_parent

    die_with_parent(parent_pid)
    lock = open(_run_lock_path(Path(run_dir)), "w")  # noqa: SIM115 (held until exit)
    fcntl.flock(lock, fcntl.LOCK_EX)
    logging.basicConfig(level=logging.WARNING, filename=str(Path(run_dir) / "fly.log"),
                        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s")
    from canopy.fly import fly_isolated

    run = RunSpec(**spec)
    code, _report = fly_isolated(run.scenario_target, Path(run_dir), controller=run.controller,
                                 speed=options.speed, seed=run.seed, timeout_s=options.timeout_s,
                                 show=False, conditions=run.conditions_target,
                                 policy=run.policy_target, prefix="camp")
    sys.exit(code)


def prepare_run(run_dir: Path, spec: RunSpec) -> None:
    """Clear what an unfinished flight left in ``run_dir`` and write its ``run.json``."""
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    (run_dir / RUN_FILE).write_text(json.dumps(spec.to_dict(), indent=1))


def start_flight(spec: RunSpec, run_dir: Path,
                 options: FlightOptions) -> multiprocessing.process.BaseProcess:
    """Start one run in a fresh process (``spawn``: nothing of this process's threads or
    Zenoh state is inherited); it gets SIGTERM if this process dies.

    A flight of the same run left by a campaign that was killed (``kill -9``) may still be
    landing: its process holds the run's lock, so this waits for it to end before the folder
    is cleared and the run flown again."""
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    with open(_run_lock_path(run_dir), "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            logger.warning("an earlier flight of %s is still ending; waiting for it",
                           spec.run_id)
            fcntl.flock(lock, fcntl.LOCK_EX)
    prepare_run(run_dir, spec)
    proc = multiprocessing.get_context("spawn").Process(
        target=_flight_child, args=(spec.to_dict(), str(run_dir), options, os.getpid()),
        name=f"campaign-{spec.run_id}")
    proc.start()
    return proc


def _ray_flight(spec: dict[str, Any], run_dir: str,
                options: FlightOptions) -> dict[str, Any] | None:
    """A Ray task: fly one run in a fresh process on the node, return its report (None: none).

    Cancelling the task (the campaign interrupted) sends the flight SIGTERM: it lands first.
    """
    run = RunSpec(**spec)
    proc = start_flight(run, Path(run_dir), options)
    try:
        proc.join()
    except KeyboardInterrupt:  # ray.cancel
        if proc.pid is not None:
            os.kill(proc.pid, signal.SIGTERM)
        proc.join()
        raise
    try:
        report: dict[str, Any] = json.loads((Path(run_dir) / "report.json").read_text())
    except (OSError, ValueError):
        return None
    return report


# ----------------------------------------------------------------------------- running

class _Stop:
    """SIGINT/SIGTERM while the campaign runs: remember it (the flights are told to land)."""

    def __init__(self) -> None:
        self.requested = False

    def __call__(self, signum: int, _frame: object) -> None:
        if not self.requested:
            print(f"\ncanopy campaign: {signal.Signals(signum).name}: landing the flights in "
                  f"progress; run the same campaign again to resume", file=sys.stderr)
        self.requested = True


@contextlib.contextmanager
def _locked(out_dir: Path) -> Iterator[None]:
    """Hold ``<out>/.lock``: two campaigns never fly into one out folder at once."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / ".lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise CampaignBusyError(f"another campaign is flying into {out_dir}") from None
        yield


class CampaignBusyError(RuntimeError):
    """The out folder is in use by another campaign."""


def _progress(done: int, total: int, spec: RunSpec, report: dict[str, Any] | None,
              started: float, *, run_dir: Path) -> None:
    raw = report or _read_report(run_dir)
    verdict = "no report" if raw is None else "pass" if passed(raw) else \
        f"FAIL ({raw.get('failure')})"
    if report is None and raw is not None:
        verdict += ": not finished, flown again when the campaign is run again"
    elapsed = time.monotonic() - started
    print(f"[{done}/{total}] {spec.run_id}: {verdict}  ({elapsed:.0f} s)", flush=True)


def _run_pool(todo: list[RunSpec], out_dir: Path, options: FlightOptions, workers: int,
              stop: _Stop) -> dict[str, dict[str, Any] | None]:
    """Fly ``todo`` with at most ``workers`` flights at once; reports by run id."""
    pending = list(todo)
    running: dict[str, tuple[RunSpec, multiprocessing.process.BaseProcess]] = {}
    reports: dict[str, dict[str, Any] | None] = {}
    signalled = False
    started = time.monotonic()
    while pending or running:
        while pending and len(running) < workers and not stop.requested:
            spec = pending.pop(0)
            running[spec.run_id] = (spec, start_flight(spec, out_dir / "runs" / spec.run_id,
                                                       options))
        if stop.requested and not signalled:
            for _spec, proc in running.values():
                if proc.pid is not None and proc.is_alive():
                    os.kill(proc.pid, signal.SIGTERM)
            signalled = True
        for run_id, (spec, proc) in list(running.items()):
            proc.join(timeout=0.1)
            if proc.exitcode is None:
                continue
            del running[run_id]
            report = finished_report(out_dir / "runs" / run_id, spec)
            reports[run_id] = report
            _progress(len(reports), len(todo), spec, report, started,
                      run_dir=out_dir / "runs" / run_id)
        if stop.requested and not running:
            break
        time.sleep(0.2)
    return reports


RAY_LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
"""Set to 0 before Ray is imported, Ray runs as on one machine: its node address is 127.0.0.1
and its servers listen there only (``--ray local``)."""


def _run_ray(todo: list[RunSpec], out_dir: Path, options: FlightOptions, address: str, *,
             workers: int, stop: _Stop) -> dict[str, dict[str, Any] | None]:
    """Fly ``todo`` as Ray tasks (one CPU each) on the cluster at ``address`` (``local``: a
    private local instance on 127.0.0.1 with ``workers`` CPUs and no dashboard)."""
    if address == "local":
        # Ray turns a loopback node address into the host's own and binds its servers there;
        # its single-machine mode keeps every server on 127.0.0.1. Read when ray is imported.
        os.environ.setdefault(RAY_LOOPBACK_ENV, "0")
    import ray

    if address == "local":
        ray.init(address="local", num_cpus=workers, include_dashboard=False,
                 _node_ip_address="127.0.0.1", log_to_driver=False,
                 configure_logging=False)
    else:
        ray.init(address=address, log_to_driver=False)
    reports: dict[str, dict[str, Any] | None] = {}
    started = time.monotonic()
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_flight)
        refs = {task.remote(spec.to_dict(), str((out_dir / "runs" / spec.run_id).resolve()),
                            options): spec for spec in todo}
        cancelled = False
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
            if stop.requested and not cancelled:
                for ref in refs:
                    ray.cancel(ref)
                cancelled = True
            for ref in ready:
                spec = refs.pop(ref)
                run_dir = out_dir / "runs" / spec.run_id
                try:
                    remote = ray.get(ref)
                except (ray.exceptions.TaskCancelledError, ray.exceptions.RayTaskError) as exc:
                    if not cancelled:
                        logger.error("run %s: %s", spec.run_id, exc)
                    remote = None
                if remote is not None and finished_report(run_dir, spec) is None:
                    # The node's run folder is not this one (no shared file system).
                    from canopy.fly import write_report

                    prepare_run(run_dir, spec)
                    write_report(run_dir / "report.json", remote)
                report = finished_report(run_dir, spec)
                reports[spec.run_id] = report
                if not cancelled:
                    _progress(len(reports), len(todo), spec, report, started, run_dir=run_dir)
    finally:
        ray.shutdown()
    return reports


def run_campaign(campaign: Campaign, *, workers: int | None = None,
                 ray_address: str | None = None) -> int:
    """Fly a campaign (resuming where an earlier one stopped), write its results; exit code
    (see the module docstring)."""
    workers = workers or len(os.sched_getaffinity(0)) or 1  # the cores this process may use
    out_dir = campaign.out_dir
    grid = campaign_grid(campaign)
    options = FlightOptions(speed=campaign.speed, timeout_s=campaign.timeout_s)
    stop = _Stop()
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with _locked(out_dir):
            (out_dir / "campaign.json").write_text(json.dumps(
                {"name": campaign.name, "speed": campaign.speed, "timeout_s": campaign.timeout_s,
                 "sample": campaign.sample, "sample_seed": campaign.sample_seed,
                 "runs": [s.to_dict() for s in grid]}, indent=1))
            done = {s.run_id: r for s in grid
                    if (r := finished_report(out_dir / "runs" / s.run_id, s)) is not None}
            todo = [s for s in grid if s.run_id not in done]
            where = f"Ray at {ray_address}" if ray_address else f"{workers} local workers"
            print(f"campaign {campaign.name}: {len(grid)} runs, {len(done)} finished earlier, "
                  f"{len(todo)} to fly on {where}; out {out_dir}", flush=True)
            if todo:
                flown = (_run_ray(todo, out_dir, options, ray_address, workers=workers, stop=stop)
                         if ray_address else _run_pool(todo, out_dir, options, workers, stop))
                done.update({k: v for k, v in flown.items() if v is not None})
            rows = [report_row(s, done[s.run_id]) for s in grid if s.run_id in done]
            write_results(rows, out_dir)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    missing = len(grid) - len(rows)
    print(f"campaign {campaign.name}: {len(rows)}/{len(grid)} runs finished, "
          f"{sum(r['passed'] for r in rows)} passed; {out_dir / 'summary.md'}")
    if stop.requested:
        return 130
    return 0 if missing == 0 else 1


# ----------------------------------------------------------------------------- results

ROW_KEYS = ("run_id", "scenario", "condition", "controller", "policy", "seed", "passed",
            "completed", "failure", "fallback_engaged")
"""The inputs and verdict columns of ``results.parquet``."""
NUMBER_KEYS = ("collisions", "targets_total", "targets_inspected", "duration_sim_s", "wall_s",
               "realtime_factor", "planning_s", "tracking_err_rmse_m", "tracking_err_p95_m",
               "tracking_err_max_m", "yaw_tracking_err_rmse_deg", "cross_track_rmse_m",
               "cross_track_max_m", "min_clearance_m", "view_pose_err_m", "view_pose_err_deg",
               "view_pose_settle_s", "radial_err_rmse_m", "pointing_err_rmse_deg",
               "altitude_err_max_m", "yaw_coverage_deg", "time_on_primary_s")
"""The headline metrics (floats; a per-target list becomes its worst, inf when a target was
never reached) of ``results.parquet``."""
SUMMARY_METRICS = (("tracking_err_rmse_m", "tracking RMSE m"),
                   ("cross_track_rmse_m", "cross-track RMSE m"),
                   ("min_clearance_m", "clearance m"),
                   ("view_pose_err_m", "view-pose err m (worst)"),
                   ("duration_sim_s", "sim s"))
"""The metrics of ``summary.md`` and ``metrics.png``: (column, header)."""


def _number(value: Any) -> float | None:
    if isinstance(value, list):
        if not value:
            return None
        return math.inf if any(v is None for v in value) else float(max(value))
    if value is None or isinstance(value, bool):
        return None if value is None else float(value)
    return float(value)


def report_row(spec: RunSpec, report: dict[str, Any]) -> dict[str, Any]:
    """One ``results.parquet`` row: the run's inputs, pass/fail, headline metrics, report."""
    row: dict[str, Any] = {
        "run_id": spec.run_id, "scenario": spec.scenario, "condition": spec.conditions,
        "controller": spec.controller, "policy": spec.policy, "seed": spec.seed,
        "passed": passed(report), "completed": bool(report.get("completed")),
        "failure": report.get("failure"),
        "fallback_engaged": bool(report.get("fallback_engaged"))}
    row.update({key: _number(report.get(key)) for key in NUMBER_KEYS})
    row["report_json"] = json.dumps(report, sort_keys=True)
    return row


def results_table(rows: list[dict[str, Any]]) -> Any:
    """The rows as a :class:`pyarrow.Table` with a fixed schema (also when empty)."""
    import pyarrow as pa

    fields = [pa.field("run_id", pa.string()), pa.field("scenario", pa.string()),
              pa.field("condition", pa.string()), pa.field("controller", pa.string()),
              pa.field("policy", pa.string()), pa.field("seed", pa.int64()),
              pa.field("passed", pa.bool_()), pa.field("completed", pa.bool_()),
              pa.field("failure", pa.string()), pa.field("fallback_engaged", pa.bool_()),
              *(pa.field(k, pa.float64()) for k in NUMBER_KEYS),
              pa.field("report_json", pa.string())]
    return pa.Table.from_pylist(rows, schema=pa.schema(fields))


def _percentile(values: list[float], q: float) -> float:
    """Linear-interpolated percentile (numpy's default) where an inf stays inf."""
    ordered = sorted(values)
    pos = q / 100.0 * (len(ordered) - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    if ordered[lo] == ordered[hi]:
        return ordered[lo]
    return ordered[lo] + (pos - lo) * (ordered[hi] - ordered[lo])


def _quartiles(values: list[float]) -> tuple[float, float, float]:
    q1, med, q3 = (_percentile(values, q) for q in (25.0, 50.0, 75.0))
    return q1, med, q3


def _fmt(value: float) -> str:
    if math.isinf(value):
        return "never"
    return f"{value:.3f}" if abs(value) < 10 else f"{value:.1f}"


def summary_table(rows: list[dict[str, Any]]) -> str:
    """``summary.md``: a row per cell (scenario × condition × controller × policy) with its
    runs, pass rate, and each headline metric's median [p25–p75] over the cell's runs ("–":
    not applicable; "never": a target never reached counts as infinitely far)."""
    cells: dict[tuple[str, str, str, str], list[dict[str, Any]]] = {}
    for row in rows:
        key = (row["scenario"], row["condition"], row["controller"], row["policy"] or "–")
        cells.setdefault(key, []).append(row)
    header = ["scenario", "condition", "controller", "policy", "runs", "passed",
              *(h for _k, h in SUMMARY_METRICS)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key in sorted(cells):
        group = cells[key]
        npass = sum(bool(r["passed"]) for r in group)
        out = [*key, str(len(group)), f"{npass}/{len(group)} ({100.0 * npass / len(group):.0f} %)"]
        for metric, _h in SUMMARY_METRICS:
            values = [float(r[metric]) for r in group if r.get(metric) is not None]
            if not values:
                out.append("–")
                continue
            q1, med, q3 = _quartiles(values)
            out.append(_fmt(med) if len(values) == 1 else f"{_fmt(med)} [{_fmt(q1)}–{_fmt(q3)}]")
        lines.append("| " + " | ".join(out) + " |")
    return "\n".join(lines) + "\n"


def plot_metrics(rows: list[dict[str, Any]], path: Path) -> None:
    """``metrics.png``: per headline metric, its distribution per condition (box and runs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conditions = sorted({r["condition"] for r in rows})
    fig, axes = plt.subplots(1, len(SUMMARY_METRICS), figsize=(4 * len(SUMMARY_METRICS), 4),
                             dpi=100, squeeze=False)
    for ax, (metric, label) in zip(axes[0], SUMMARY_METRICS, strict=True):
        data = [[float(r[metric]) for r in rows if r["condition"] == c
                 and r.get(metric) is not None and math.isfinite(float(r[metric]))]
                for c in conditions]
        positions = [i + 1 for i, d in enumerate(data) if d]
        if positions:
            ax.boxplot([d for d in data if d], positions=positions, widths=0.5)
            for pos, values in zip(positions, [d for d in data if d], strict=True):
                ax.plot([pos] * len(values), values, "o", alpha=0.5, color="tab:blue")
        ax.set_xticks(range(1, len(conditions) + 1), conditions)
        ax.set_title(label)
        if not positions:
            ax.text(0.5, 0.5, "not applicable", transform=ax.transAxes, ha="center")
    fig.suptitle(f"{len(rows)} runs")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_results(rows: list[dict[str, Any]], out_dir: Path) -> None:
    """``results.parquet``, ``summary.md`` and ``metrics.png`` in ``out_dir``."""
    import pyarrow.parquet as pq

    tmp = out_dir / ".results.parquet.tmp"
    pq.write_table(results_table(rows), tmp)
    os.replace(tmp, out_dir / "results.parquet")
    (out_dir / "summary.md").write_text(
        f"# Campaign: {len(rows)} finished runs\n\nPer cell: pass rate (completed, no "
        f"fallback), then median [25th–75th percentile] over the cell's runs.\n\n"
        + summary_table(rows))
    plot_metrics(rows, out_dir / "metrics.png")


# ----------------------------------------------------------------------------- comparing

EXACT_KEYS = ("passed", "completed", "failure", "fallback_engaged", "collisions",
              "targets_total", "targets_inspected")
"""Per-run results that the same seed reproduces exactly, whoever flies it (measured: two
flights of one seed differ only in wall-clock-dependent continuous metrics)."""
BANDED_KEYS = ("duration_sim_s", "tracking_err_rmse_m", "cross_track_rmse_m",
               "min_clearance_m", "radial_err_rmse_m", "pointing_err_rmse_deg",
               "view_pose_err_m", "altitude_err_max_m")
"""Per-run metrics that agree within :func:`metrics_agree`'s band: the ground station streams
setpoints on the wall clock, so when they arrive in sim time depends on the machine's load (as
between ``--speed 1`` and ``max``, ``tests/system/test_fly.py``)."""


def metrics_agree(key: str, a: float | None, b: float | None) -> bool:
    """Whether two flights' values of a :data:`BANDED_KEYS` metric agree: both None, or within
    10 % relative plus a floor in the metric's unit (0.1 deg, 0.2 s, 2 mm) — the band of
    ``tests/system/test_fly.py``'s speed-1-vs-max test."""
    if a is None or b is None:
        return a is None and b is None
    if math.isinf(a) or math.isinf(b):
        return a == b
    floor = 0.1 if key.endswith("_deg") else 0.2 if key.endswith("_s") else 2e-3
    return abs(a - b) <= 0.10 * max(abs(a), abs(b)) + floor


def compare_runs(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> list[str]:
    """Differences between two campaigns' rows of the same runs (by run id): one line each
    (exact keys equal, banded keys in :func:`metrics_agree`'s band; a run in one only)."""
    by_id = {r["run_id"]: r for r in b}
    problems = []
    for row in a:
        other = by_id.pop(row["run_id"], None)
        if other is None:
            problems.append(f"{row['run_id']}: only in the first")
            continue
        problems += [f"{row['run_id']}: {k} {row[k]!r} != {other[k]!r}" for k in EXACT_KEYS
                     if row[k] != other[k]]
        problems += [f"{row['run_id']}: {k} {row[k]!r} vs {other[k]!r} beyond the band"
                     for k in BANDED_KEYS if not metrics_agree(k, row[k], other[k])]
    problems += [f"{run_id}: only in the second" for run_id in by_id]
    return problems


def read_results(out_dir: Path) -> list[dict[str, Any]]:
    """The rows of a campaign's ``results.parquet``."""
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = pq.read_table(out_dir / "results.parquet").to_pylist()
    return rows


def main(argv: list[str] | None = None) -> int:
    """``python -m canopy.campaign compare OUT_A OUT_B``: whether two campaigns of the same
    runs (e.g. on the pool and on Ray) gave the same per-run results (:func:`compare_runs`);
    exit 0 the same, 1 not, 2 a folder without ``results.parquet``."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m canopy.campaign")
    ops = parser.add_subparsers(dest="op", required=True)
    compare = ops.add_parser("compare", help="compare two campaigns' per-run results")
    compare.add_argument("a", type=Path)
    compare.add_argument("b", type=Path)
    args = parser.parse_args(argv)
    try:
        a, b = read_results(args.a), read_results(args.b)
    except (OSError, ValueError) as exc:
        print(f"canopy.campaign compare: {exc}", file=sys.stderr)
        return 2
    problems = compare_runs(a, b)
    for line in problems:
        print(line)
    print(f"{len(a)} and {len(b)} runs: "
          f"{'the same per-run results' if not problems else f'{len(problems)} differences'} "
          f"(exact: {', '.join(EXACT_KEYS)}; within the band: {', '.join(BANDED_KEYS)})")
    return 0 if not problems else 1


if __name__ == "__main__":
    raise SystemExit(main())
