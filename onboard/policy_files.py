"""The shipped RL policies' files and how a policy is named, without importing torch.

A process that only names or locates a policy (``canopy fly``'s argument check and its
report's SHA-256 of the flying policy) imports this module instead of
:mod:`onboard.policy`, which loads torch for inference.
"""

from __future__ import annotations

from pathlib import Path

POLICY_DIR = Path(__file__).resolve().parent / "policies"
"""Where the shipped policies live."""
DEFAULT_POLICY_PATH = POLICY_DIR / "paper_hover.pt"
"""The shipped policy with the paper's interface (17 inputs, 4 rpm outputs)."""

DEFAULT_POLICY = "paper_track"
"""The default flying policy, by name: the tracking policy (its observation takes the
reference's velocity, acceleration and yaw rate; for a still reference it is the paper's).
``paper_hover`` (:data:`DEFAULT_POLICY_PATH`), the paper's exact policy, stays selectable and
is the default of ``canopy eval``."""


def policy_path(name_or_path: str | Path) -> Path:
    """A shipped policy's file by name (``paper_hover``, ``paper_track``), or a path as given.

    Raises:
        FileNotFoundError: Neither a shipped policy nor an existing file.
    """
    shipped = POLICY_DIR / f"{name_or_path}.pt"
    if shipped.is_file():
        return shipped
    path = Path(name_or_path)
    if path.is_file():
        return path
    names = ", ".join(sorted(p.stem for p in POLICY_DIR.glob("*.pt")))
    raise FileNotFoundError(f"no policy {str(name_or_path)!r}: not a shipped policy ({names}) "
                            "nor a file")
