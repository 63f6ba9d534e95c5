"""The flight recorder: every vehicle state, motor command, reference setpoint and event.

Runs as its own process (``python -m canopy.recorder``, started by the supervisor with
``canopy up --record DIR``), a plain Zenoh subscriber of the stack's keys. It writes a
columnar log: a folder of Parquet files, one per table and chunk (``states-000001.parquet``,
``truth-…``, ``motors-…``, ``reference-…``, ``setpoints-…``, ``events-…``), each written to a
temporary name and renamed when complete, every ``flush_period_s`` (1 s); a restarted
recorder continues the chunk numbering and never overwrites a file. So a crash of any
process, the recorder's own included, loses at most the last second of what the recorder
has received, and every file on disk is whole (a recorder that has just started at
``--speed max`` receives its streams late while it drains what queued during its start-up:
README, "Failure behaviour").

Why Parquet chunks rather than MCAP: the metrics and figures are column-wise numpy work
(pyarrow reads a column straight into an array), a chunk file per second makes crash
safety a rename instead of a recovery step, and pandas/polars/DuckDB read the folder as
one dataset. (:func:`read_flight_log` is the one reader the project needs; ``canopy export
mcap`` (:mod:`canopy.export_mcap`) turns a log into one MCAP file for Foxglove.)

Tables (world ENU, SI units, sim time ``t_sim_s`` on every row):

- ``states``: the odometry the autopilot flew on (``vehicle/state``, with the conditions'
  noise): step_id, t_sim_s, x/y/z_m, vx/vy/vz_m_s, qx/qy/qz/qw, p/q/r_rad_s (body FLU),
  rpm0..3, in_contact, collision, collision_count, stall_count, rejected_commands;
- ``truth``: the ground truth of each tick (``vehicle/truth``), the same columns; every
  metric is computed on it;
- ``motors``: step_id, t_sim_s, cmd_rpm0..3, and what the autopilot flew that tick:
  ref_x/y/z_m, ref_yaw_rad (the reference after the onboard clamp; has_reference false on the
  ground) and fallback (the runtime-assurance backup answered);
- ``reference``: the ground station's planned reference before any shaping
  (``gs/reference``): seq, t_sim_s, x/y/z_m, vx/vy/vz_m_s, ax/ay/az_m_s2, yaw_rad,
  yaw_rate_rad_s, segment_index, segment_kind (``path``, ``hold``, ``turn``, ``scan``,
  ``orbit``), target_index (−1 unless a view-pose hold);
- ``setpoints`` (SET_POSITION_TARGET_LOCAL_NED on mavlink/up, converted to ENU): t_sim_s
  (the setpoint's stamp, ``time_boot_ms``), x/y/z_m, yaw_rad, type_mask, frame, and
  rx_t_sim_s: the sim time of the newest state the recorder had when the frame reached it
  (the bus's arrival time in sim time; ``rx_t_sim_s − t_sim_s`` > 0: it came after its stamp,
  so the autopilot extrapolated the one before);
- ``events``: t_sim_s, kind (``statustext``, ``mode``, ``armed``, ``recorder``: a restarted
  recorder's gap), text. t_sim_s: for a downlink event, the sim time of the autopilot's tick
  that sent it (the sample's attachment, :func:`protocol.codec.decode_sim_stamp`); for one
  without a valid stamp (a frame before the first state, another sender; counted in
  ``bad_stamps`` when the stamp is malformed), like ``rx_t_sim_s``, the sim time of the newest
  state the recorder had when it arrived, which lags by the two streams' skew (the downlink
  from onboard, the states from sim_bridge: 0.01–0.03 s measured at ``--speed max``).

A write that fails (a full disk, a file-size limit: ``ENOSPC``, ``EFBIG``; the recorder
ignores ``SIGXFSZ`` so a size limit is an error, not its death) loses that chunk's rows of
that table, never the recorder: it counts them, logs the error and keeps recording. Its
status file ``recorder-status.json`` (:data:`STATUS_FILE`, written at start, after every
failed write and at the end) says whether the log is complete and, if not, from which sim
time on rows are missing (:func:`read_recorder_status`); ``canopy fly``'s report carries it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import re
import signal
import threading
import time
from collections import defaultdict
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

import pyarrow as pa
import pyarrow.parquet as pq
import zenoh
from pymavlink.dialects.v20 import common as mavlink2

from canopy.events import DownlinkEvents
from canopy.views import MalformedSamples
from protocol.codec import (
    decode_motor_command,
    decode_planned_reference,
    decode_sim_stamp,
    decode_vehicle_state,
)
from protocol.errors import ProtocolError
from protocol.frames import ned_to_enu, yaw_ned_to_enu_rad
from protocol.keys import Keys
from protocol.messages import SEGMENT_KINDS, MotorCommand, PlannedReference, VehicleState
from protocol.process import (
    add_common_arguments,
    die_with_supervisor,
    exit_process,
    install_stop_handlers,
    keys_from_args,
    setup_logging,
    zenoh_config_from_args,
)
from protocol.px4 import parse_selected
from protocol.session import open_session

logger = logging.getLogger(__name__)

TABLES = ("states", "truth", "motors", "reference", "setpoints", "events")
_SETPOINT_MSG_IDS = frozenset((mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,))
"""The uplink messages the ``setpoints`` table records (the others are not parsed)."""

_CHUNK_NAME = re.compile(r"^[a-z]+-(\d{6})\.parquet$")

DRAIN_BATCH = 1000
"""Samples recorded between two looks at the flush clock (a backlog delays a chunk by one
batch at most)."""

QUIET_S = 0.2
"""At stop: the bus counts as drained once nothing arrived for this long, s (wall)."""

DRAIN_LIMIT_S = 2.0
"""At stop: the longest the recorder keeps draining before its final write, s (wall)."""

STATUS_FILE = "recorder-status.json"
"""The recorder's status file in the flight log folder (see :func:`read_recorder_status`)."""

STATUS_VERSION = 1


def state_row(s: VehicleState) -> dict[str, Any]:
    """One row of the ``states`` / ``truth`` tables (world ENU, SI units)."""
    (x, y, z), (vx, vy, vz) = s.pos_world_m, s.vel_world_m_s
    qx, qy, qz, qw = s.quat_world_xyzw
    p, q, r = s.omega_body_rad_s
    r0, r1, r2, r3 = s.motor_rpm
    return {
        "step_id": s.step_id, "t_sim_s": s.t_sim_s, "x_m": x, "y_m": y, "z_m": z,
        "vx_m_s": vx, "vy_m_s": vy, "vz_m_s": vz, "qx": qx, "qy": qy, "qz": qz, "qw": qw,
        "p_rad_s": p, "q_rad_s": q, "r_rad_s": r, "rpm0": r0, "rpm1": r1, "rpm2": r2,
        "rpm3": r3, "in_contact": s.in_contact, "collision": s.collision,
        "collision_count": s.collision_count, "stall_count": s.stall_count,
        "rejected_commands": s.rejected_commands}


def reference_row(r: PlannedReference) -> dict[str, Any]:
    """One row of the ``reference`` table (world ENU, SI units; the segment kind by name).

    Raises:
        ProtocolError: ``segment_kind`` is not an index into :data:`SEGMENT_KINDS`.
    """
    x, y, z = r.pos_world_m
    vx, vy, vz = r.vel_world_m_s
    ax, ay, az = r.acc_world_m_s2
    if not 0 <= r.segment_kind < len(SEGMENT_KINDS):
        raise ProtocolError(f"PlannedReference.segment_kind: {r.segment_kind} is not one of "
                            f"0..{len(SEGMENT_KINDS) - 1}")
    return {"seq": r.seq, "t_sim_s": r.t_sim_s, "x_m": x, "y_m": y, "z_m": z,
            "vx_m_s": vx, "vy_m_s": vy, "vz_m_s": vz, "ax_m_s2": ax, "ay_m_s2": ay,
            "az_m_s2": az, "yaw_rad": r.yaw_enu_rad, "yaw_rate_rad_s": r.yaw_rate_enu_rad_s,
            "segment_index": r.segment_index,
            "segment_kind": SEGMENT_KINDS[r.segment_kind], "target_index": r.target_index}


def motors_row(m: MotorCommand) -> dict[str, Any]:
    """One row of the ``motors`` table: the command (rpm) and the reference flown (ENU, m, rad)."""
    r0, r1, r2, r3 = m.motor_rpm
    x, y, z = m.ref_pos_world_m
    return {"step_id": m.step_id, "t_sim_s": m.t_sim_s, "cmd_rpm0": r0, "cmd_rpm1": r1,
            "cmd_rpm2": r2, "cmd_rpm3": r3, "ref_x_m": x, "ref_y_m": y, "ref_z_m": z,
            "ref_yaw_rad": m.ref_yaw_enu_rad, "has_reference": m.has_reference,
            "fallback": m.fallback}


def event_row(t_sim_s: float, kind: str, text: str) -> dict[str, Any]:
    """One row of the ``events`` table: sim time (s), kind (see the module docstring), text."""
    return {"t_sim_s": t_sim_s, "kind": kind, "text": text}


def warm_up_parquet() -> None:
    """Convert and write one small table in memory, so that the first chunk is on time.

    pyarrow's first conversion of Python rows imports pandas (hundreds of modules), which is
    far longer than writing a chunk; done lazily, it would fall in the recorder's first flush
    and stretch the loss a crash can cause beyond one chunk period.
    """
    table = pa.Table.from_pylist([{"t_sim_s": 0.0, "step_id": 0, "flag": True, "text": ""}])
    pq.write_table(table, pa.BufferOutputStream())


def write_table_chunk(folder: Path, table: str, chunk: int,
                      rows: Sequence[dict[str, Any]]) -> None:
    """Write one table's rows as ``<table>-<chunk>.parquet`` in ``folder``.

    The file is written to a temporary name and renamed when complete (a reader never sees
    a partial file); a failed write leaves no file behind.

    Raises:
        OSError: The write failed (full disk, file-size limit, ...).
    """
    final = Path(folder) / f"{table}-{chunk:06d}.parquet"
    tmp = final.with_suffix(".parquet.tmp")
    try:
        pq.write_table(pa.Table.from_pylist(list(rows)), tmp)
        os.replace(tmp, final)
    except BaseException:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            logger.warning("could not remove %s", tmp)
        raise


def write_chunk(folder: Path, chunk: int, rows: Mapping[str, Sequence[dict[str, Any]]]) -> int:
    """Write each non-empty table of ``rows`` as ``<table>-<chunk>.parquet`` in ``folder``.

    Each file is written to a temporary name and renamed when complete (a reader never sees
    a partial file). Returns the number of rows written.

    Raises:
        OSError: A write failed (the tables before it are written).
    """
    written = 0
    for table, table_rows in rows.items():
        if not table_rows:
            continue
        write_table_chunk(folder, table, chunk, table_rows)
        written += len(table_rows)
    return written


def read_recorder_status(folder: Path) -> dict[str, Any]:
    """What the recorder says of the flight log in ``folder``.

    Returns:
        ``{"complete": bool, "incomplete_from_sim_s": float | None, "rows_written": int,
        "rows_dropped": int, "write_errors": int, "last_error": str | None, "finished":
        bool}``. ``complete`` is False when rows were lost (``incomplete_from_sim_s``: the sim
        time of the first lost row, s), and also when the recorder did not finish (crashed,
        killed) or left no readable status (then ``incomplete_from_sim_s`` is None: unknown).
    """
    path = Path(folder) / STATUS_FILE
    try:
        body = json.loads(path.read_text())
        if not isinstance(body, dict) or body.get("v") != STATUS_VERSION:
            raise ValueError(f"not a version-{STATUS_VERSION} recorder status")
    except (OSError, ValueError) as exc:
        return {"complete": False, "incomplete_from_sim_s": None, "rows_written": None,
                "rows_dropped": None, "write_errors": None, "finished": False,
                "last_error": f"no readable {STATUS_FILE} ({exc})"}
    status = {k: body.get(k) for k in ("complete", "incomplete_from_sim_s", "rows_written",
                                       "rows_dropped", "write_errors", "last_error",
                                       "finished")}
    if not status["finished"]:
        status["complete"] = False
        status["last_error"] = status["last_error"] or "the recorder did not finish"
    return status


def last_chunk_index(folder: Path) -> int:
    """The highest chunk number already in a flight log folder (0 when there is none)."""
    numbers = [int(m.group(1)) for p in Path(folder).glob("*-*.parquet")
               if (m := _CHUNK_NAME.match(p.name))]
    return max(numbers, default=0)


def _last_logged_sim_s(folder: Path) -> float | None:
    """The newest sim time in a flight log folder's ``states`` chunks (None: none readable)."""
    for path in sorted(Path(folder).glob("states-*.parquet"), reverse=True):
        try:
            times = pq.read_table(path, columns=["t_sim_s"])["t_sim_s"].to_pylist()
        except (OSError, pa.ArrowException):
            continue
        if times:
            return float(max(times))
    return None


class FlightRecorder:
    """Subscribes to the stack and writes Parquet chunks. Call :meth:`run`, then :meth:`close`."""

    def __init__(self, session: zenoh.Session, keys: Keys, out_dir: Path,
                 flush_period_s: float = 1.0) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.flush_period_s = flush_period_s
        # One subscriber for every key, so samples are handled in the order they arrived.
        self._sub = session.declare_subscriber(keys.vehicle_all,
                                               zenoh.handlers.FifoChannel(65536))
        warm_up_parquet()  # after subscribing: what arrives meanwhile queues, nothing is missed
        self._handlers = {keys.vehicle_state: self._on_state,
                          keys.vehicle_truth: self._on_truth,
                          keys.vehicle_motors: self._on_motors,
                          keys.gs_reference: self._on_reference,
                          keys.mavlink_up: self._on_up, keys.mavlink_down: self._on_down}
        self._down_key = keys.mavlink_down  # its samples' attachment is their sim stamp
        self._rows: dict[str, list[dict[str, Any]]] = defaultdict(list)
        # A restarted recorder continues the numbering: it never overwrites a chunk, and it
        # marks the gap with an event (kind ``recorder``) at its first state.
        self._chunk = last_chunk_index(self.out_dir)
        self._gap_from_sim_s = _last_logged_sim_s(self.out_dir) if self._chunk else None
        self._stop = threading.Event()
        self._parser_up = mavlink2.MAVLink(None)
        self._parser_up.robust_parsing = True
        self._events = DownlinkEvents()
        self._t_sim_s = 0.0
        self.rejected = 0
        self._bad_stamps = MalformedSamples(logger, "sim stamp (its events stamped on arrival)")
        self.rows_written = 0
        self.rows_dropped = 0
        self.write_errors = 0
        self.incomplete_from_sim_s: float | None = None
        self.last_error: str | None = None
        self.finished = False
        self._write_status()

    def stop(self) -> None:
        """Make :meth:`run` return (thread- and signal-safe)."""
        self._stop.set()

    # ------------------------------------------------------------------ decoding
    def _on_state(self, payload: bytes) -> None:
        s = decode_vehicle_state(payload)
        self._t_sim_s = s.t_sim_s
        if self._gap_from_sim_s is not None:
            self._event("recorder", f"recorder restarted: nothing logged between t_sim "
                                    f"{self._gap_from_sim_s:.2f} and {s.t_sim_s:.2f} s")
            logger.warning("restarted: the log has a gap from t_sim %.2f to %.2f s",
                           self._gap_from_sim_s, s.t_sim_s)
            self._gap_from_sim_s = None
        self._rows["states"].append(state_row(s))

    def _on_truth(self, payload: bytes) -> None:
        self._rows["truth"].append(state_row(decode_vehicle_state(payload)))

    def _on_reference(self, payload: bytes) -> None:
        self._rows["reference"].append(reference_row(decode_planned_reference(payload)))

    def _on_motors(self, payload: bytes) -> None:
        self._rows["motors"].append(motors_row(decode_motor_command(payload)))

    def _on_up(self, payload: bytes) -> None:
        for msg in parse_selected(self._parser_up, payload, _SETPOINT_MSG_IDS):
            if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                x, y, z = (float(v) for v in ned_to_enu((msg.x, msg.y, msg.z)))
                self._rows["setpoints"].append({
                    "t_sim_s": msg.time_boot_ms / 1000.0, "x_m": x, "y_m": y,
                    "z_m": z, "yaw_rad": float(yaw_ned_to_enu_rad(msg.yaw)),
                    "type_mask": msg.type_mask, "frame": msg.coordinate_frame,
                    "rx_t_sim_s": self._t_sim_s})

    @property
    def bad_stamps(self) -> int:
        """Downlink samples whose sim-time attachment was malformed (their events kept)."""
        return self._bad_stamps.count

    def _on_down(self, payload: bytes, attachment: bytes | None = None) -> None:
        t_sim_s = self._t_sim_s
        if attachment is not None:
            try:
                t_sim_s = decode_sim_stamp(attachment)
            except ProtocolError as exc:
                self._bad_stamps.record(self._down_key, exc)
        for kind, text in self._events.feed(payload):
            self._event(kind, text, t_sim_s)

    def _event(self, kind: str, text: str, t_sim_s: float | None = None) -> None:
        """Log an event at ``t_sim_s``, s (None: the newest state's sim time)."""
        self._rows["events"].append(
            event_row(self._t_sim_s if t_sim_s is None else t_sim_s, kind, text))

    # ------------------------------------------------------------------ writing
    @property
    def complete(self) -> bool:
        """No row was lost so far."""
        return self.rows_dropped == 0

    def flush(self) -> None:
        """Write every non-empty table as one new chunk file (atomic rename).

        A table whose write fails loses this chunk's rows (counted, logged, and the status
        file updated); the other tables and later chunks are still written.
        """
        if not any(self._rows.values()):
            return
        self._chunk += 1
        rows, self._rows = self._rows, defaultdict(list)
        for table, table_rows in rows.items():
            if not table_rows:
                continue
            try:
                write_table_chunk(self.out_dir, table, self._chunk, table_rows)
            except OSError as exc:
                self._lost(table, table_rows, exc)
            else:
                self.rows_written += len(table_rows)

    def _lost(self, table: str, rows: Sequence[dict[str, Any]], exc: OSError) -> None:
        first = min((r["t_sim_s"] for r in rows if math.isfinite(r["t_sim_s"])),
                    default=self._t_sim_s)
        if self.incomplete_from_sim_s is None or first < self.incomplete_from_sim_s:
            self.incomplete_from_sim_s = float(first)
        self.rows_dropped += len(rows)
        self.write_errors += 1
        self.last_error = f"{table}-{self._chunk:06d}.parquet: {exc}"
        log = logger.error if self.write_errors <= 5 or self.write_errors % 100 == 0 \
            else logger.debug
        log("flight log write failed (%s): %d %s rows lost; the log is incomplete from "
            "t_sim %.2f s (%d rows lost so far); still recording", self.last_error, len(rows),
            table, self.incomplete_from_sim_s, self.rows_dropped)
        self._write_status()

    def _write_status(self) -> None:
        """Write :data:`STATUS_FILE` (atomic); a failure is logged, never raised."""
        body = {"v": STATUS_VERSION, "complete": self.complete,
                "incomplete_from_sim_s": self.incomplete_from_sim_s,
                "rows_written": self.rows_written, "rows_dropped": self.rows_dropped,
                "write_errors": self.write_errors, "last_error": self.last_error,
                "finished": self.finished}
        path = self.out_dir / STATUS_FILE
        tmp = path.with_suffix(".json.tmp")
        try:
            tmp.write_text(json.dumps(body) + "\n")
            os.replace(tmp, path)
        except OSError as exc:
            logger.error("cannot write the recorder status %s: %s", path, exc)
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)

    def run(self) -> None:
        """Record until :meth:`stop`; flush every ``flush_period_s``, and once more at the end."""
        next_flush = time.monotonic() + self.flush_period_s
        while not self._stop.is_set():
            idle = self._drain(DRAIN_BATCH) == 0
            now = time.monotonic()
            if now >= next_flush:
                self.flush()
                # On the schedule, not a period after this flush ended: a slow write does not
                # push every later chunk back (after one later than a period: a period on).
                next_flush += self.flush_period_s
                if next_flush <= now:
                    next_flush = now + self.flush_period_s
            if idle:
                time.sleep(0.005)
        # The supervisor stops the recorder after every publisher: record what is still in
        # flight until the bus has been quiet for QUIET_S (at most DRAIN_LIMIT_S), then write.
        quiet_since = time.monotonic()
        drain_until = quiet_since + DRAIN_LIMIT_S
        while time.monotonic() < drain_until and time.monotonic() - quiet_since < QUIET_S:
            if self._drain(5000):
                quiet_since = time.monotonic()
            else:
                time.sleep(0.005)
        self.flush()
        self.finished = True
        self._write_status()

    def _drain(self, limit: int) -> int:
        """Record up to ``limit`` queued samples; return how many there were."""
        count = 0
        while count < limit:
            sample = self._sub.try_recv()
            if sample is None:
                break
            count += 1
            key = str(sample.key_expr)
            handler = self._handlers.get(key)
            if handler is None:
                continue
            try:
                if key == self._down_key and (attachment := sample.attachment) is not None:
                    self._on_down(sample.payload.to_bytes(), attachment.to_bytes())
                else:
                    handler(sample.payload.to_bytes())
            except (ProtocolError, mavlink2.MAVError) as exc:
                self.rejected += 1
                logger.debug("recorder skipped a sample on %s: %s", key, exc)
        return count

    def close(self) -> None:
        """Undeclare the subscriber."""
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            logger.debug("undeclare failed", exc_info=True)


def _read_chunk(path: Path) -> pa.Table:
    with pq.ParquetFile(path) as chunk:
        return chunk.read()


def read_flight_log(folder: Path, tables: Sequence[str] = TABLES) -> dict[str, pa.Table]:
    """Read every whole chunk of a flight log; one table per kind, rows in chunk order
    (``tables``: only those kinds)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"no flight log folder at {folder}")
    out = {}
    for table in tables:
        parts = sorted(folder.glob(f"{table}-*.parquet"))
        # ParquetFile.read, not read_table: the same table, without importing pyarrow.dataset
        # (0.4 s on a fresh interpreter here) and ~2× faster per chunk file.
        out[table] = pa.concat_tables([_read_chunk(p) for p in parts]) if parts \
            else pa.table({})
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m canopy.recorder --out DIR``: record until SIGTERM/SIGINT."""
    parser = argparse.ArgumentParser(prog="python -m canopy.recorder", description=__doc__)
    add_common_arguments(parser)
    parser.add_argument("--out", type=Path, required=True, help="flight log folder")
    parser.add_argument("--flush-period", type=float, default=1.0, help="chunk period, s")
    args = parser.parse_args(argv)
    setup_logging(args.log_level, "recorder")
    die_with_supervisor()
    # A file-size limit must fail a write (EFBIG, counted and survived), not kill the process.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    session = open_session(zenoh_config_from_args(args, "recorder"))
    try:
        recorder = FlightRecorder(session, keys_from_args(args), args.out, args.flush_period)
        install_stop_handlers(recorder.stop)
        token = session.liveliness().declare_token(keys_from_args(args).alive("recorder"))
        logger.info("recording to %s", args.out)
        recorder.run()
        token.undeclare()
        recorder.close()
        if recorder.rejected:
            logger.info("recorder skipped %d samples it could not decode", recorder.rejected)
        if recorder.bad_stamps:
            logger.info("recorder stamped the events of %d downlink samples on arrival (bad "
                        "sim stamp)", recorder.bad_stamps)
        if recorder.complete:
            logger.info("recorder stopped: %d rows written", recorder.rows_written)
        else:
            logger.error("recorder stopped: %d rows written, %d lost in %d failed writes; "
                         "the log is incomplete from t_sim %.2f s", recorder.rows_written,
                         recorder.rows_dropped, recorder.write_errors,
                         recorder.incomplete_from_sim_s)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    exit_process(main())
