"""A deterministic train/test split of posed frames, for scoring a capture on its own frames."""
from __future__ import annotations

from ..core.errors import InputError
from ..core.frames import Frame


def held_out_index(every: int, offset: int | None = None) -> int:
    """The index mod `every` that is held out: `offset`, or by default every // 2 (the middle
    of each run of `every` frames). Raises InputError naming the field of a bad value."""
    if every < 2:
        raise InputError(f"every: a held-out frame every N frames needs N >= 2, got {every}")
    at = every // 2 if offset is None else offset
    if not 0 <= at < every:
        raise InputError(f"offset: the held-out index mod {every} must be in 0..{every - 1}, got {offset}")
    return at


def holdout_split(frames: list[Frame], every: int, offset: int | None = None
                  ) -> tuple[list[Frame], list[Frame]]:
    """(train, test) of the frames sorted by name: index i is a test frame when i % every ==
    offset (default every // 2). The `every` offsets 0..every-1 are the folds of a
    cross-validation: each frame is held out in exactly one."""
    at = held_out_index(every, offset)
    ordered = sorted(frames, key=lambda f: f.name)
    test = [f for i, f in enumerate(ordered) if i % every == at]
    train = [f for i, f in enumerate(ordered) if i % every != at]
    if not test or not train:
        raise InputError(f"{len(ordered)} frame(s) leave {'no test frame' if not test else 'no training frame'}"
                         f" when every {every}th is held out")
    return train, test
