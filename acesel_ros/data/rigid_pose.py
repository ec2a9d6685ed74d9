"""How rigid a pose read from a file must be, for every reader that reads poses from files."""
from __future__ import annotations

import numpy as np

from ..core.errors import InputError
from ..core.geometry import is_rigid

# Orthonormality tolerance: text with ~6 decimals is off by ~1e-6; a scaled or sheared matrix is
# off by far more than this.
RIGID_TOL = 1e-3


def check_rigid(T: np.ndarray, where: str, what: str) -> None:
    """InputError `WHERE: WHAT is not a rigid transform (...)` unless T is one within RIGID_TOL."""
    if not is_rigid(T, tol=RIGID_TOL):
        raise InputError(f"{where}: {what} is not a rigid transform (rotation must be "
                         f"orthonormal with det +1 and the last row 0 0 0 1)")
