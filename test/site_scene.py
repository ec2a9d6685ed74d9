"""The site tests' scene and schedule: a generated corridor (one room 10 x 4 x 3 m, no boxes)
with a camera walk along its length and back, so that a grid of 5 m cells splits it in two
cells of about 24 frames, and a mapping schedule of a few seconds per cell (a scene memory
from the rendered depth does the localizing)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

ROOM = (10.0, 4.0, 3.0)
N_FRAMES = 48
CELL_SIZE, OVERLAP = 5.0, 1.0
# `cpu` with these fields: 60 head iterations of a narrow head, a small buffer, no warm-up
SCHEDULE = dict(image_height=96, max_iterations=60, buffer_size=20_000, batch_size=1024,
                head_width=64, samples_per_image=512, memory_rows=5000, memory_dims=32,
                device="cpu", sampling={"strategy": "random"})
# the same as acesel-map flags
FLAGS = (["--preset", "cpu", "--sampling", "random", "--device", "cpu"]
         + [a for k, v in SCHEDULE.items() if k not in ("device", "sampling")
            for a in ("--set", f"{k}={v}")]
         + ["--cell-size", str(CELL_SIZE), "--overlap", str(OVERLAP)])


def corridor_poses(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """n camera-to-world poses: half walk +x at y = 1.6 looking ahead, half walk back at
    y = 2.4, both at 1.5 m with a little wander; x from 1 to 9."""
    from acesel_lab.scenes.synthetic import look_pose

    poses = []
    for i in range(n):
        back = i >= n // 2
        t = (i - n // 2) / max(1, n - n // 2 - 1) if back else i / max(1, n // 2 - 1)
        x = 9.0 - 8.0 * t if back else 1.0 + 8.0 * t
        p = np.array([x, 2.4 if back else 1.6, 1.5]) + rng.normal(0, 0.05, 3)
        yaw = (np.pi if back else 0.0) + 0.5 * np.sin(5 * t) + rng.normal(0, 0.05)
        poses.append(look_pose(p, yaw, rng.normal(0, 0.03), rng.normal(0, 0.02)))
    return poses


def corridor_scene(out_dir, n_frames: int = N_FRAMES, height: int = 96, seed: int = 5) -> Path:
    """Write the corridor's mapping frames (with depth) as an ACE folder `out_dir`."""
    from acesel_lab.scenes.synthetic import RoomSpec, build_room, default_K, render_frames
    from acesel_ros.data.ace_layout import write_ace_folder

    rng = np.random.default_rng(seed)
    quads = build_room(rng, RoomSpec(size=ROOM, n_boxes=0, n_posters=10, plain_fraction=0.0))
    width = int(round(height * 4 / 3))
    frames = render_frames(quads, corridor_poses(rng, n_frames), default_K(height, width),
                           height, width, "map_")
    return write_ace_folder(frames, out_dir)
