"""Checks of the float tensors a site reads back from its own untrusted files (the retrieval
file, a cell's pooled vectors): finite values, and rows of unit length within UNIT_TOLERANCE.
A refusal is an InputError of one line naming the file and the tensor."""
from __future__ import annotations

import numpy as np

from ..core.errors import InputError

UNIT_TOLERANCE = 0.02  # how far a stored unit row's length may be from 1 (float16 storage)


def check_finite(label: str, name: str, values: np.ndarray) -> None:
    if not np.isfinite(values).all():
        raise InputError(f"{label}: tensor {name} holds non-finite values (NaN or inf)")


def check_unit_rows(label: str, name: str, rows: np.ndarray) -> None:
    norms = np.linalg.norm(rows, axis=1)
    off = np.abs(norms - 1.0) > UNIT_TOLERANCE
    if off.any():
        raise InputError(f"{label}: tensor {name} holds a row of length "
                         f"{float(norms[off][0]):.3g}, not unit length")
