"""The endpoint's memory across restarts: GCS-set parameters and the signing key, on disk.

:class:`StateDirPersistence` is the endpoint's :class:`~onboard.mavlink.config.Persistence`
over a vehicle's folder of the state directory (:class:`protocol.state_dir.VehicleStateDir`);
:func:`restore` gives a new endpoint what an earlier run of the autopilot was told. A state
file that breaks its format is logged (naming the file and the field) and ignored; it never
stops the autopilot.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from onboard.mavlink.endpoint import MavlinkEndpoint
from protocol.px4 import signing_timestamp
from protocol.state_dir import StateFileError, VehicleStateDir

logger = logging.getLogger(__name__)


@dataclass(slots=True)
class StateDirPersistence:
    """Keeps GCS-set parameters and the SETUP_SIGNING key in a vehicle's state folder.

    Attributes:
        folder: The vehicle's state folder.
        params: Every persisted parameter, id → value (also ids this controller lacks, so
            switching controllers back keeps them).
    """

    folder: VehicleStateDir
    params: dict[str, float] = field(default_factory=dict)

    def save_param(self, name: str, value: float) -> None:
        """Persist one parameter (the whole file is rewritten, atomically)."""
        self.params[name] = float(value)
        self.folder.save_params(self.params)

    def save_signing(self, key: bytes | None, initial_timestamp: int) -> None:
        """Persist the signing key (0600), or remove it when signing was turned off."""
        self.folder.save_signing(key, initial_timestamp)


def restore(endpoint: MavlinkEndpoint, folder: VehicleStateDir, *,
            restore_signing: bool = True) -> StateDirPersistence:
    """Apply what ``folder`` holds to ``endpoint`` and make it persist there from now on.

    Each persisted parameter is set as a PARAM_SET would (one that this autopilot lacks or
    now refuses is logged and skipped); the persisted signing key is turned on unless
    ``restore_signing`` is False (a key given on the command line wins). The local-link
    secret is loaded (created if missing) so SETUP_SIGNING can come over the gateway.

    Returns:
        The persistence now attached to ``endpoint``.
    """
    persistence = StateDirPersistence(folder)
    try:
        persistence.params = folder.load_params()
    except (StateFileError, OSError) as exc:
        logger.error("persisted parameters ignored: %s", exc)
    for name, value in persistence.params.items():
        try:
            endpoint.set_param(name, value)
        except (KeyError, ValueError) as exc:
            logger.warning("persisted parameter %s = %s not applied: %s", name, value, exc)
        else:
            logger.info("persisted parameter %s = %s applied (from %s)", name, value,
                        folder.params_file)
    if restore_signing:
        try:
            signing = folder.load_signing()
        except (StateFileError, OSError) as exc:
            logger.error("persisted signing key ignored: %s", exc)
            signing = None
        if signing is not None:
            key, stamp = signing
            endpoint.set_signing_key(key, max(stamp, signing_timestamp(time.time())))
            logger.info("signing on: key from %s", folder.signing_file)
    try:
        endpoint.local_link_secret = folder.link_secret()
    except (StateFileError, OSError) as exc:
        logger.error("no local-link secret (%s): SETUP_SIGNING will be refused", exc)
    endpoint.persistence = persistence
    return persistence
