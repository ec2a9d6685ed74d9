"""The one error type of message decoding."""
from __future__ import annotations

from ..core.errors import InputError


class DecodeError(InputError):
    """A message field cannot be used; str(e) is one line naming the field and the problem.

    An InputError, so a command that reads a bad bag exits with status 2."""
