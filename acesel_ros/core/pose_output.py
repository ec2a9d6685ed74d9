"""From the localizer's answer to what the node publishes: one pose and covariance pipeline.

    T_acesel_cam, C (the solver's σ²(JᵀJ)⁻¹, or none)
      1. C <- covariance_scale * C                       (core/covariance.py)
      2. alignment: the acesel map frame's similarity in map_frame (core/alignment.py):
         T <- S T,  C <- J_S C J_Sᵀ  (position block x s², rotated)
      3. base frame, if set: T <- T inv(T_base_cam), C <- lever-arm Jacobian (core/extrinsic.py)
         (after the alignment: camera_to_base is in metres of the robot, i.e. of map_frame)
      4. C missing or unusable -> FALLBACK_COVARIANCE
      5. floors on the diagonal, in map_frame axes (core/covariance.py)

`acesel_pose` runs the pose steps backwards (3, then 2): a pose of the published frame in
map_frame (e.g. one received on `initialpose`) -> the camera's pose in the acesel map frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .alignment import Similarity
from .covariance import (FALLBACK_COVARIANCE, CovariancePolicy, floor_covariance,
                         scale_covariance, usable_covariance)
from .extrinsic import camera_to_base_covariance, camera_to_base_pose


@dataclass(frozen=True)
class PoseOutput:
    alignment: Similarity = field(default_factory=Similarity)
    T_base_cam: Optional[np.ndarray] = None  # None: publish the camera optical frame
    covariance: CovariancePolicy = field(default_factory=CovariancePolicy)

    def apply(self, T_acesel_cam: np.ndarray,
              cov: Optional[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(T, C) of the published frame in map_frame."""
        c = scale_covariance(cov, self.covariance.scale) if usable_covariance(cov) else None
        T = self.alignment.apply_pose(T_acesel_cam)
        if c is not None:
            c = self.alignment.apply_covariance(c)
        if self.T_base_cam is not None:
            if c is not None:
                c = camera_to_base_covariance(c, T, self.T_base_cam)
            T = camera_to_base_pose(T, self.T_base_cam)
        if c is None:
            c = FALLBACK_COVARIANCE
        return T, floor_covariance(c, self.covariance.floor_variances)

    def acesel_pose(self, T_map_out: np.ndarray) -> np.ndarray:
        """The inverse of `apply`'s pose: T_acesel_cam from the published frame's pose in
        map_frame (the base's with T_base_cam: T_map_cam = T_map_base T_base_cam; else the
        camera's), then the alignment's inverse (X_acesel = R^T (X_map - t) / s)."""
        T = np.asarray(T_map_out, dtype=np.float64)
        if self.T_base_cam is not None:
            T = T @ self.T_base_cam
        return self.alignment.inverse().apply_pose(T)
