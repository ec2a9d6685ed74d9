"""Test-side launcher: the real localizer node in the real process (acesel_ros.ros.process.run)
with a fake engine injected, so the node's ROS behaviour is testable without a map.

    python test/fake_localizer_node.py --ros-args -p map_path:=anything ...

The fake's answer is a function of the image it was given, so a test can check what the node
decoded and which K it passed:
  g = the image (grey) or its first channel (RGB's R);
  inliers = g[0, 0]  (g[0, 0] == 7 makes localize() raise);
  pose: rotation FAKE_R, translation (g[0, 1], K[0, 0], K[0, 2]); covariance diag(COV_DIAG).
Env FAKE_LOCALIZER_DELAY_S (test code only) makes each localize() take that long.
Map: a map_path that is no file is accepted (nothing is read); an existing file must start with
FAKE_MAP_MAGIC, else loading raises MapFormatError (one line, as the real map check does).
"""
from __future__ import annotations

import functools
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from acesel_ros.core.errors import MapFormatError  # noqa: E402
from acesel_ros.core.geometry import quat_to_rotmat  # noqa: E402
from acesel_ros.ros.localizer_node import LocalizerNode  # noqa: E402
from acesel_ros.ros.process import run  # noqa: E402

FAKE_Q_WXYZ = (0.8, 0.2, -0.4, 0.4)  # any non-trivial rotation; normalised by quat_to_rotmat
FAKE_R = quat_to_rotmat(FAKE_Q_WXYZ)
COV_DIAG = (0.01, 0.02, 0.03, 0.04, 0.05, 0.06)
FAKE_MAP_MAGIC = b"FAKE-MAP"


@dataclass
class FakeResult:
    ok: bool
    pose: np.ndarray
    inliers: int
    covariance: np.ndarray
    time_ms: float
    timings: dict = field(default_factory=dict)


class FakeLocalizer:
    def __init__(self, map_path, encoder_path=None, device="auto", min_inliers=None,
                 image_height=None, site=None):
        if os.path.isfile(map_path):
            with open(map_path, "rb") as f:
                if f.read(len(FAKE_MAP_MAGIC)) != FAKE_MAP_MAGIC:
                    raise MapFormatError(f"{map_path}: not a map (fake engine: no "
                                         f"{FAKE_MAP_MAGIC.decode()} header)")
        self.image_height = image_height or 480
        self.delay = float(os.environ.get("FAKE_LOCALIZER_DELAY_S", "0"))

    def localize(self, image: np.ndarray, K: np.ndarray) -> FakeResult:
        t0 = time.perf_counter()
        if self.delay:
            time.sleep(self.delay)
        g = image if image.ndim == 2 else image[:, :, 0]
        if int(g[0, 0]) == 7:
            raise RuntimeError("fake engine failure")
        T = np.eye(4)
        T[:3, :3] = FAKE_R
        T[:3, 3] = [float(g[0, 1]), float(K[0, 0]), float(K[0, 2])]
        return FakeResult(True, T, int(g[0, 0]), np.diag(COV_DIAG),
                          (time.perf_counter() - t0) * 1e3)


if __name__ == "__main__":
    sys.exit(run(functools.partial(LocalizerNode, FakeLocalizer), sys.argv[1:]))
