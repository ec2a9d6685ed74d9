"""Errors that mean "the user gave us something bad" (CLI exit status 2)."""


class InputError(ValueError):
    """Bad input: the message is one line and names the file, topic or field."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


class MapFormatError(InputError):
    """A map file is corrupt, truncated, of another version or of another encoder."""
