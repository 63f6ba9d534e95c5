"""The stack's state directory: what a vehicle keeps across restarts of its processes.

Where: ``--state-dir DIR`` when a process is given one, else ``$XDG_STATE_HOME/canopy``
(default ``~/.local/state/canopy``, the XDG base-directory rule). One folder per vehicle,
``<state>/<namespace>/<vehicle id>/`` (:class:`VehicleStateDir`), holding:

- ``params.json`` — the parameters a GCS set over MAVLink (PARAM_SET), so a restarted
  autopilot keeps them: ``{"v": 1, "params": {"MIS_TAKEOFF_ALT": 2.0, ...}}``;
- ``signing.json`` (mode 0600) — the MAVLink 2 signing key a ``SETUP_SIGNING`` set:
  ``{"v": 1, "key_hex": "<64 hex digits>", "initial_timestamp": <10 µs since 2015>}``;
- ``local-link.key`` (mode 0600) — 32 random bytes shared by the processes of this host
  only. The ground station's UDP gateway tags each ``SETUP_SIGNING`` it received on its
  loopback link with ``HMAC-SHA256(secret, frame)`` (:func:`tag_local_frame`), and the
  autopilot accepts ``SETUP_SIGNING`` only with a valid tag (:func:`untag_local_frame`),
  so a key cannot be set from another host, nor by a bus client that cannot read this
  folder.

Every file is written to a temporary name and renamed (a reader never sees half a file);
a file that breaks its format is refused with a :class:`StateFileError` naming it and the
field.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from protocol.errors import FileFormatError

STATE_FORMAT_VERSION = 1
LOCAL_LINK_TAG_LEN = 32
"""Bytes of the HMAC-SHA256 tag in front of a frame on the local-link key."""

SIGNING_KEY_LEN = 32


class StateFileError(FileFormatError):
    """A state file (parameters, signing key, link secret) that breaks its format."""

    kind = "state"


def default_state_dir(env: Mapping[str, str] | None = None) -> Path:
    """``$XDG_STATE_HOME/canopy``, or ``~/.local/state/canopy`` when it is unset or relative."""
    env = os.environ if env is None else env
    base = env.get("XDG_STATE_HOME", "")
    if not base or not os.path.isabs(base):  # the XDG rule: a relative value is ignored
        base = os.path.join(env.get("HOME") or str(Path.home()), ".local", "state")
    return Path(base) / "canopy"


def _atomic_write(path: Path, text: str, mode: int = 0o644) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _read_json(path: Path) -> dict[str, Any] | None:
    """The JSON map in ``path`` (None if there is no file); StateFileError if it is not one."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    try:
        body = json.loads(text)
    except json.JSONDecodeError as exc:
        raise StateFileError(str(path), [("(document)", f"not JSON ({exc})")]) from None
    if not isinstance(body, dict):
        raise StateFileError(str(path), [("(document)", "must be a JSON object")])
    if body.get("v") != STATE_FORMAT_VERSION:
        raise StateFileError(str(path), [("v", f"must be {STATE_FORMAT_VERSION} "
                                               f"(got {body.get('v')!r})")])
    return body


class VehicleStateDir:
    """The state folder of one vehicle (created on the first write).

    Args:
        root: The stack's state directory (:func:`default_state_dir` or ``--state-dir``).
        namespace: Key namespace of the stack.
        vehicle_id: Vehicle id.
    """

    def __init__(self, root: Path, namespace: str, vehicle_id: str) -> None:
        self.path = Path(root) / namespace / vehicle_id

    @property
    def params_file(self) -> Path:
        """``params.json``: the parameters a GCS set."""
        return self.path / "params.json"

    @property
    def signing_file(self) -> Path:
        """``signing.json``: the signing key a SETUP_SIGNING set (0600)."""
        return self.path / "signing.json"

    @property
    def link_secret_file(self) -> Path:
        """``local-link.key``: the secret of the gateway → autopilot local link (0600)."""
        return self.path / "local-link.key"

    @property
    def mission_file(self) -> Path:
        """``mission.json``: the ground station's record of its current mission."""
        return self.path / "mission.json"

    # ------------------------------------------------------------------ mission record
    def load_mission_record(self) -> dict[str, Any] | None:
        """The ground station's last mission record: ``mission`` (name), ``mission_id``,
        ``phase``, ``via`` (None when there is none).

        Raises:
            StateFileError: The file is not a valid mission record (names the field).
        """
        body = _read_json(self.mission_file)
        if body is None:
            return None
        problems = [(name, "must be a string") for name in ("mission", "mission_id", "phase")
                    if not isinstance(body.get(name), str)]
        if problems:
            raise StateFileError(str(self.mission_file), problems)
        return {k: body[k] for k in ("mission", "mission_id", "phase", "via") if k in body}

    def save_mission_record(self, *, mission: str, mission_id: str, phase: str,
                            via: str) -> None:
        """Write the ground station's mission record (atomic). Raises OSError if it cannot."""
        self.path.mkdir(parents=True, exist_ok=True)
        body = {"v": STATE_FORMAT_VERSION, "mission": mission, "mission_id": mission_id,
                "phase": phase, "via": via}
        _atomic_write(self.mission_file, json.dumps(body) + "\n")

    # ------------------------------------------------------------------ parameters
    def load_params(self) -> dict[str, float]:
        """The persisted parameters, id → value ({} when none were saved).

        Raises:
            StateFileError: The file is not a valid parameter file (names the entry).
        """
        body = _read_json(self.params_file)
        if body is None:
            return {}
        params = body.get("params")
        if not isinstance(params, dict):
            raise StateFileError(str(self.params_file), [("params", "must be an object")])
        out: dict[str, float] = {}
        problems = []
        for name, value in params.items():
            if not isinstance(name, str) or not 0 < len(name) <= 16:
                problems.append((f"params.{name}", "a parameter id of 1..16 characters"))
            elif isinstance(value, bool) or not isinstance(value, int | float) \
                    or not math.isfinite(value):
                problems.append((f"params.{name}", f"a finite number (got {value!r})"))
            else:
                out[name] = float(value)
        if problems:
            raise StateFileError(str(self.params_file), problems)
        return out

    def save_params(self, params: Mapping[str, float]) -> None:
        """Write every persisted parameter (atomic). Raises OSError if it cannot."""
        self.path.mkdir(parents=True, exist_ok=True)
        body = {"v": STATE_FORMAT_VERSION, "params": {k: float(v) for k, v in params.items()}}
        _atomic_write(self.params_file, json.dumps(body, indent=1, sort_keys=True) + "\n")

    # ------------------------------------------------------------------ signing key
    def load_signing(self) -> tuple[bytes, int] | None:
        """The persisted signing key and its initial timestamp (None: signing not set up).

        Raises:
            StateFileError: The file is not a valid signing file.
        """
        body = _read_json(self.signing_file)
        if body is None:
            return None
        key_hex, stamp = body.get("key_hex"), body.get("initial_timestamp", 0)
        try:
            key = bytes.fromhex(key_hex) if isinstance(key_hex, str) else b""
        except ValueError:
            key = b""
        if len(key) != SIGNING_KEY_LEN:
            raise StateFileError(str(self.signing_file),
                                 [("key_hex", f"{2 * SIGNING_KEY_LEN} hex digits")])
        if isinstance(stamp, bool) or not isinstance(stamp, int) or not 0 <= stamp < 2**48:
            raise StateFileError(str(self.signing_file),
                                 [("initial_timestamp", f"an integer in 0..2^48 (got {stamp!r})")])
        return key, stamp

    def save_signing(self, key: bytes | None, initial_timestamp: int = 0) -> None:
        """Persist the signing key (0600), or remove it (``key`` None: signing off)."""
        if key is None:
            with contextlib.suppress(FileNotFoundError):
                self.signing_file.unlink()
            return
        if len(key) != SIGNING_KEY_LEN:
            raise ValueError(f"a signing key has {SIGNING_KEY_LEN} bytes, got {len(key)}")
        self.path.mkdir(parents=True, exist_ok=True)
        body = {"v": STATE_FORMAT_VERSION, "key_hex": key.hex(),
                "initial_timestamp": int(initial_timestamp)}
        _atomic_write(self.signing_file, json.dumps(body) + "\n", mode=0o600)

    # ------------------------------------------------------------------ local link
    def link_secret(self) -> bytes:
        """The local-link secret, created (0600) by whichever process asks first.

        Raises:
            OSError: The folder cannot be written or read.
            StateFileError: The file is there but not 32 bytes.
        """
        path = self.link_secret_file
        try:
            secret = path.read_bytes()
        except FileNotFoundError:
            self.path.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "wb") as f:
                f.write(os.urandom(LOCAL_LINK_TAG_LEN))
            try:
                os.link(tmp, path)  # atomic, and fails if another process was first
            except FileExistsError:
                pass
            finally:
                os.unlink(tmp)
            secret = path.read_bytes()
        if len(secret) != LOCAL_LINK_TAG_LEN:
            raise StateFileError(str(path), [("(document)", f"{LOCAL_LINK_TAG_LEN} bytes "
                                                            f"(got {len(secret)})")])
        return secret


def tag_local_frame(secret: bytes, frame: bytes) -> bytes:
    """``HMAC-SHA256(secret, frame) + frame``: a frame as the gateway relays it locally."""
    return hmac.new(secret, frame, hashlib.sha256).digest() + frame


def untag_local_frame(secret: bytes, payload: bytes) -> bytes | None:
    """The frame of a tagged payload, or None if the tag is wrong (constant-time compare)."""
    if len(payload) <= LOCAL_LINK_TAG_LEN:
        return None
    tag, frame = payload[:LOCAL_LINK_TAG_LEN], payload[LOCAL_LINK_TAG_LEN:]
    expected = hmac.new(secret, frame, hashlib.sha256).digest()
    return frame if hmac.compare_digest(tag, expected) else None
