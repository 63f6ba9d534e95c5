"""The one error type a decoder raises for anything it refuses."""


class ProtocolError(ValueError):
    """A payload that is not a valid message of the expected type and schema version.

    The message names what is wrong (field, expected type or range, what arrived), so a
    process can count and log it and carry on.
    """
