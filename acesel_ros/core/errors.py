"""Errors that mean "the user gave us something bad" (CLI exit status 2)."""


class InputError(ValueError):
    """Bad input: the message is one line and names the file, topic or field."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).split()))


class MapFormatError(InputError):
    """A map file is corrupt, truncated, of another version or of another encoder."""


class ConfigError(InputError):
    """A configuration value is out of range or unknown; `field` names it (e.g. "heads",
    "sampling.strategy"), so that a front end can name its own flag for it."""

    def __init__(self, field: str, reason: str):
        self.field = field
        self.reason = " ".join(str(reason).split())
        super().__init__(f"{field}: {self.reason}")
