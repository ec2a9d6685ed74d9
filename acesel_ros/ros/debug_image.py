"""The node's `~/debug_image`: the query image with the pose's RANSAC inliers drawn and the
verdict written on it (inliers, published or not, and why), for RViz. The node builds it only
while someone subscribes."""
from __future__ import annotations

from typing import Optional

import cv2
import numpy as np
from sensor_msgs.msg import Image

GREEN, RED, AMBER = (40, 220, 40), (230, 40, 40), (240, 180, 20)
MAX_DRAWN = 3000  # inliers drawn at most (evenly subsampled beyond)


def draw(image: np.ndarray, inlier_px: Optional[np.ndarray], lines: list[str],
         published: bool) -> np.ndarray:
    """An HxWx3 uint8 RGB picture: `image` (grey or RGB), a dot on each inlier pixel and the
    text `lines` on a dark band at the top, green when published, red otherwise."""
    rgb = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB) if image.ndim == 2 else image.copy()
    h, w = rgb.shape[:2]
    radius = max(1, round(h / 240))
    if inlier_px is not None and len(inlier_px):
        px = np.asarray(inlier_px, np.float64)
        if len(px) > MAX_DRAWN:
            px = px[np.linspace(0, len(px) - 1, MAX_DRAWN).astype(int)]
        for x, y in np.round(px).astype(int):
            if 0 <= x < w and 0 <= y < h:
                cv2.circle(rgb, (int(x), int(y)), radius, AMBER, -1, cv2.LINE_AA)
    scale = max(0.4, h / 960)
    line_h = int(28 * scale) + 4
    band = min(h, line_h * len(lines) + 6)
    rgb[:band] = (rgb[:band] * 0.35).astype(np.uint8)
    colour = GREEN if published else RED
    for i, text in enumerate(lines):
        cv2.putText(rgb, text, (6, line_h * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, scale,
                    colour, max(1, round(2 * scale)), cv2.LINE_AA)
    return rgb


def image_msg(rgb: np.ndarray, header) -> Image:
    """An rgb8 sensor_msgs/Image with the query's header (stamp and camera frame)."""
    h, w = rgb.shape[:2]
    msg = Image(height=h, width=w, encoding="rgb8", is_bigendian=0, step=3 * w)
    msg.header = header
    msg.data = np.ascontiguousarray(rgb).tobytes()
    return msg
