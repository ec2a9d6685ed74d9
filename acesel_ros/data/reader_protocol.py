"""What every dataset reader offers (Reader) and what a read is asked for (ReadOptions)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Protocol

from ..core.frames import Frame
from .bag.options import BagSource


@dataclass(frozen=True)
class ReadOptions:
    """`split`: the split of an ACE SCENE or of transforms_SPLIT.json (other formats return all
    their frames). `require_poses`: an ACE folder without poses/ is an error. `bag`: what to
    read from a bag (its path is replaced by the path read). `progress`: progress bars.
    `on_summary`: called with a bag read's summary dict."""

    split: str = "train"
    require_poses: bool = True
    bag: Optional[BagSource] = None
    progress: bool = False
    on_summary: Optional[Callable[[dict], None]] = None


class Reader(Protocol):
    """One input format: `name`, whether a path is of this format, and its frames."""

    name: str

    def looks_for(self, options: ReadOptions) -> str:
        """What `detect` looks for, for the error when no reader recognises a path."""

    def detect(self, path: Path, options: ReadOptions) -> bool:
        """Cheap check (names of files and folders only) that `path` is of this format."""

    def read(self, path: Path, options: ReadOptions) -> list[Frame]:
        """The frames; InputError (one line naming the file or field) on bad input."""
