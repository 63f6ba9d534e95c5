"""Where a result came from: the checkout's git revision (run reports, training metadata)."""

from __future__ import annotations

import subprocess
from pathlib import Path


def git_rev(*, short: bool = False) -> str | None:
    """The git revision of the checkout this package lives in (None outside a git checkout).

    Args:
        short: Abbreviated hash (``git rev-parse --short``) instead of the full 40 digits.
    """
    cmd = ["git", "rev-parse", *(["--short"] if short else []), "HEAD"]
    try:
        out = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None
