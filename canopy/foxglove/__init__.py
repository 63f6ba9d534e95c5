"""Foxglove support: its well-known schemas as JSON Schema (:mod:`.schemas`) and a layout.

``layout.json`` (package data) is a Foxglove layout for a flight exported by
``canopy export mcap`` with the default vehicle id ``cf1``: a 3D panel that follows the frame
``cf1/base_link`` among the trunks, the targets and the planned legs of ``/forest``, plots of
the true position against the planned reference, of the tracking errors and of the commanded
rotor speeds, and a log panel on ``/events``. Import it in Foxglove (Layouts → Import).
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def layout_path() -> Path:
    """The shipped Foxglove layout, ``canopy/foxglove/layout.json``."""
    return Path(str(files(__package__) / "layout.json"))
