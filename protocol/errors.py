"""The error types of the contract: what a decoder refuses, and a file that breaks its format."""

from __future__ import annotations

from collections.abc import Collection, Sequence
from typing import ClassVar


class ProtocolError(ValueError):
    """A payload that is not a valid message of the expected type and schema version.

    The message names what is wrong (field, expected type or range, what arrived), so a
    process can count and log it and carry on.
    """


class FileFormatError(ValueError):
    """A file (forest, mission, ...) that does not follow its format.

    The message names the file, each offending field and the rule:
    ``invalid <kind> file <source>:`` then one ``<field>: <what is allowed> (got ...)`` a line.

    Attributes:
        source: The file path (or ``"<string>"`` / the given source label).
        field: The first offending field, dotted with indices (``trunk[3].radius_m``).
        problems: One line per problem found, each ``"<field>: <text>"``.
    """

    #: What kind of file, for the message (set by each subclass).
    kind: ClassVar[str] = "input"

    def __init__(self, source: str, problems: list[tuple[str, str]]) -> None:
        self.source = source
        self.field = problems[0][0]
        self.problems = tuple(f"{field}: {text}" for field, text in problems)
        lines = "\n  ".join(self.problems)
        super().__init__(f"invalid {self.kind} file {source}:\n  {lines}")


def field_path(loc: Sequence[int | str], skip: Collection[str] = ()) -> str:
    """A validation error's location as a field path (``campaign.seeds[2]``).

    ``loc`` is pydantic's ``error["loc"]``; ``skip`` the labels pydantic puts in it for the
    branches of a union (they name no field of the file).
    """
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in skip:
            continue
        else:
            out += f".{part}" if out else str(part)
    return out or "<document>"
