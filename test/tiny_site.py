"""The site tests' tiny site: ROOMS generated rooms side by side (ROOM_STEP_M apart along x),
each mapped as one cell with a token head schedule and a scene memory (which localizes), plus
one cell marked failed (no map), the retrieval file (site/retrieval_file.py) and site.json
(site/manifest.py).
conftest.py builds it once per test run (fixture `tiny_site`).

    ROOT/scene/train, ROOT/scene/test   ACE layout: every room's frames, poses in the site frame
    ROOT/site/                          the site folder
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOMS = 3
ROOM_STEP_M = 10.0  # the rooms are 6 x 5 m: 4 m of nothing between two
N_TRAIN, N_TEST, HEIGHT = 24, 6, 240
FAILED_CELL = "c003"
DONE = "site.done"


@dataclass(frozen=True)
class TinySite:
    root: Path
    scene: Path  # ACE layout, train/ and test/
    site: Path
    cells: tuple[str, ...]  # the done cells, cell i = room i

    @staticmethod
    def room_of(name: str) -> int:
        """Frame names are rI_map_NNNN / rI_query_NNNN."""
        return int(name.split("_")[0][1:])


def _room_frames(room: int):
    from acesel_lab.scenes.synthetic import RoomSpec, default_K, render_frames, room_and_loops

    rng = np.random.default_rng(11 + room)
    width = int(round(HEIGHT * 4 / 3))
    K = default_K(HEIGHT, width)
    quads, train, test = room_and_loops(rng, RoomSpec(), N_TRAIN, N_TEST)
    shift = np.eye(4)
    shift[0, 3] = ROOM_STEP_M * room
    out = []
    for poses, prefix in ((train, f"r{room}_map_"), (test, f"r{room}_query_")):
        frames = render_frames(quads, poses, K, HEIGHT, width, prefix)  # in the room's frame
        for f in frames:
            f.pose = shift @ f.pose  # then moved (with the room) to its place in the site
        out.append(frames)
    return out


def build_site(root: Path) -> TinySite:
    from acesel_ros.core import trainer
    from acesel_ros.core.config import PartitionConfig
    from acesel_ros.core.encoder import load_encoder
    from acesel_ros.data.ace_layout import read_ace_folder, write_ace_folder
    from acesel_ros.site.manifest import SiteCell, SiteManifest, write_site
    from acesel_ros.site.retrieval_file import write_retrieval
    from tiny_config import tiny_preset

    root.mkdir(parents=True, exist_ok=True)
    train, test = [], []
    for room in range(ROOMS):
        a, b = _room_frames(room)
        train += a
        test += b
    scene = root / "scene"
    write_ace_folder(train, scene / "train")
    write_ace_folder(test, scene / "test")
    frames = read_ace_folder(scene, "train")
    site = root / "site"
    # the scene memory localizes (depth labels); the head gets a token schedule
    cfg = tiny_preset(max_iterations=40, memory_rows=20_000, memory_dims=64, buffer_size=20_000,
                      batch_size=1024, sampling={"strategy": "edge"}, device="cpu")
    cells, names_of = [], []
    for room in range(ROOMS):
        name = f"c{room:03d}"
        mine = [f for f in frames if TinySite.room_of(f.name) == room]
        trainer.train_map(mine, site / "cells" / f"{name}.acesel", cfg, progress=False)
        c = np.stack([f.pose[:3, 3] for f in mine])
        frame_names = tuple(f.name for f in mine)
        cells.append(SiteCell(name=name, map=f"cells/{name}.acesel", status="done",
                              frames=frame_names, core_frames=frame_names,
                              frames_sha256=hashlib.sha256(
                                  "\n".join(frame_names).encode()).hexdigest(),
                              centre=tuple(c.mean(0)), bounds_min=tuple(c.min(0)),
                              bounds_max=tuple(c.max(0)), time_s=1.0))
        names_of.append(name)
    # a cell whose mapping failed: no map, never chosen
    cells.append(SiteCell(name=FAILED_CELL, map=f"cells/{FAILED_CELL}.acesel", status="failed",
                          frames=("nowhere",), core_frames=("nowhere",), frames_sha256="0" * 64,
                          centre=(100.0, 0.0, 1.0), bounds_min=(99.0, -1.0, 0.0),
                          bounds_max=(101.0, 1.0, 2.0), error="failed twice: test"))
    write_retrieval(site, frames, [[f"c{TinySite.room_of(f.name):03d}"] for f in frames],
                    None, "cpu", HEIGHT)
    _, sha = load_encoder(None, "cpu")
    write_site(site, SiteManifest(encoder_sha256=sha, preset="tiny",
                                  partition=PartitionConfig(cell_size=ROOM_STEP_M).to_dict(),
                                  cells=tuple(cells)))
    (root / DONE).write_text("ok\n")  # last: its presence marks a finished site
    return TinySite(root, scene, site, tuple(names_of))


def load_site(root: Path) -> TinySite | None:
    """The site that `build_site` finished in `root` before (another test process), or None."""
    if not (root / DONE).is_file():
        return None
    return TinySite(root, root / "scene", root / "site",
                    tuple(f"c{i:03d}" for i in range(ROOMS)))
