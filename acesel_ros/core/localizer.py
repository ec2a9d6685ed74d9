"""Image + K -> camera-to-world pose + confidence, from a map file.

The map is read through `mapcheck.check_map` (refused with one line if any field or tensor is
out of bounds). The localizer resizes the image to the map's model height (K scaled), encodes
it, and solves RANSAC PnP from scene coordinates per feature cell. A map with a scene memory
(core/scene_memory.py) looks them up there first and takes the memory's pose where it is found
(enough inliers); otherwise, and for a map without a memory, every head of the map predicts
them, every head's pose is solved and the one with the most inliers is kept (the heads' forward
pass runs only then). The
memory goes first because its coordinates are depth points or triangulated ones, while a head's
smooth predictions gather more inliers around a less accurate pose (docs/experiments.md,
"Choosing between the memory and the head").

`Localizer.from_checked` builds one from a map already checked, sharing an encoder already
loaded (a site's cells share one), and `localize_features` solves from features encoded once.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from numbers import Integral
from typing import Optional

import numpy as np
import torch

from .encoder import feature_centres, load_encoder, normalise_grey, resolve_device
from .errors import InputError, MapFormatError
from .frames import resize_to_height, to_grey
from .geometry import valid_intrinsics
from .mapcheck import IMAGE_HEIGHT, CheckedMap, MapInfo, check_map
from .maplayout import build_head
from .scene_memory import SceneMemory
from .solver import SolverConfig, solve_pose


@dataclass
class LocalizationResult:
    ok: bool
    pose: Optional[np.ndarray]  # 4x4 camera-to-world
    inliers: int
    covariance: Optional[np.ndarray]  # 6x6 (x, y, z, rot_x, rot_y, rot_z), map frame
    time_ms: float
    timings: dict = field(default_factory=dict)
    head: int = -1  # the pose's source: head j, or num_heads for the scene memory
    # the pose's RANSAC inliers as pixels of the image given to `localize` (N x 2, x y);
    # localize_features gives them at the model height, where its K is
    inlier_px: Optional[np.ndarray] = None


def check_image_height(image_height) -> None:
    """InputError unless `image_height` is none / 0 (the map's own) or within IMAGE_HEIGHT."""
    lo, hi = IMAGE_HEIGHT
    if image_height and (isinstance(image_height, bool)
                         or not isinstance(image_height, Integral)
                         or not lo <= image_height <= hi):
        raise InputError(f"image_height: {image_height!r} is out of range (expected an int "
                         f"in [{lo}, {hi}], or none for the map's own)")


def query_image(image: np.ndarray, K: np.ndarray, height: int) -> tuple[np.ndarray, np.ndarray]:
    """A query image (grey or RGB) and its K -> (grey at `height` pixels, K scaled to it);
    InputError for an empty image or invalid intrinsics."""
    if image is None or image.size == 0 or image.ndim not in (2, 3):
        raise InputError("image: empty or not a 2-D grey / 3-channel image")
    if not valid_intrinsics(K):
        raise InputError(f"K: invalid intrinsics {np.asarray(K).ravel().tolist()}")
    return resize_to_height(to_grey(image), K, height)


def to_image_pixels(px: Optional[np.ndarray], image_hw, model_hw) -> Optional[np.ndarray]:
    """Pixels at the model height (`query_image`'s resize) -> pixels of the image given."""
    if px is None:
        return None
    sx, sy = image_hw[1] / model_hw[1], image_hw[0] / model_hw[0]
    return (px + 0.5) * np.array([sx, sy]) - 0.5


@torch.no_grad()
def encode_query(encoder, grey: np.ndarray, device: torch.device) -> torch.Tensor:
    """A grey query image at the model height -> its 1 x C x H x W feature map on `device`
    (synchronised on CUDA, so that the stage timings are the stage's own)."""
    x = normalise_grey(torch.from_numpy(np.ascontiguousarray(grey))[None, None].to(device))
    feats = encoder(x)
    if device.type == "cuda":
        torch.cuda.synchronize()
    return feats


class Localizer:
    def __init__(self, map_path, encoder_path=None, device: str = "auto",
                 min_inliers: Optional[int] = None, image_height: Optional[int] = None,
                 solver: Optional[SolverConfig] = None):
        check_image_height(image_height)
        dev = resolve_device(device)
        encoder, encoder_sha = load_encoder(encoder_path, dev)
        checked = check_map(map_path, encoder_sha256=encoder_sha)
        self._build(checked, encoder, encoder_sha, dev, min_inliers, image_height, solver)

    @classmethod
    def from_checked(cls, checked: CheckedMap, encoder, encoder_sha: str, device,
                     min_inliers: Optional[int] = None, image_height: Optional[int] = None,
                     solver: Optional[SolverConfig] = None) -> "Localizer":
        """A localizer of a map that passed `check_map`, sharing an encoder already loaded on
        `device` (its sha256 must be the map's)."""
        check_image_height(image_height)
        if checked.info.encoder_sha256 != encoder_sha:
            raise MapFormatError(f"map file {checked.info.path}: made with encoder "
                                 f"{checked.info.encoder_sha256[:12]}, not {encoder_sha[:12]}")
        loc = cls.__new__(cls)
        loc._build(checked, encoder, encoder_sha, torch.device(device), min_inliers,
                   image_height, solver)
        return loc

    def _build(self, checked: CheckedMap, encoder, encoder_sha: str, device: torch.device,
               min_inliers, image_height, solver) -> None:
        self.device = device
        self.encoder, self.encoder_sha = encoder, encoder_sha
        self.map: MapInfo = checked.info
        self.meta = checked.metadata
        self.heads = [build_head(checked.tensors, self.map.head, j).to(self.device)
                      for j in range(self.map.num_heads)]
        self.memory: Optional[SceneMemory] = SceneMemory.from_tensors(checked.tensors)
        if self.memory is not None:
            self.memory.prepare(self.device)  # at load, not in the first query
        self.image_height = int(image_height or self.map.image_height)
        self.solver = replace(solver or SolverConfig(),
                              **({} if min_inliers is None else {"min_inliers": int(min_inliers)}))

    def encode(self, grey: np.ndarray) -> torch.Tensor:
        """A grey image at the model height -> its 1 x C x H x W feature map."""
        return encode_query(self.encoder, grey, self.device)

    @torch.no_grad()
    def head_coords(self, feats: torch.Tensor) -> list[np.ndarray]:
        """Per head, the M x 3 coordinates it predicts for the feature map's cells."""
        return [h.predict_map(feats).reshape(-1, 3).cpu().numpy().astype(np.float64) for h in self.heads]

    @torch.no_grad()
    def memory_coords(self, feats: torch.Tensor) -> np.ndarray:
        """The M x 3 coordinates of the scene memory's most similar rows (the map must have one)."""
        return self.memory.predict_map(feats).reshape(-1, 3).cpu().numpy().astype(np.float64)

    @staticmethod
    def pixels(feats: torch.Tensor) -> np.ndarray:
        """The M x 2 pixel centres of the feature map's cells, in the order of the coordinates."""
        hf, wf = feats.shape[-2:]
        return feature_centres(hf, wf).reshape(-1, 2).numpy().astype(np.float64)

    def predict(self, grey: np.ndarray) -> tuple[np.ndarray, list[np.ndarray], dict]:
        """Encode + regress: (pixel centres M x 2, per head M x 3 coordinates, timings ms).
        A map with a scene memory gets one more list of coordinates after its heads': those of
        the memory's most similar rows."""
        t0 = time.perf_counter()
        feats = self.encode(grey)
        t1 = time.perf_counter()
        coords = self.head_coords(feats)
        t2 = time.perf_counter()
        timings = {"encoder_ms": 1e3 * (t1 - t0), "head_ms": 1e3 * (t2 - t1)}
        if self.memory is not None:
            coords.append(self.memory_coords(feats))
            timings["memory_ms"] = 1e3 * (time.perf_counter() - t2)
        return self.pixels(feats), coords, timings

    def localize(self, image: np.ndarray, K: np.ndarray) -> LocalizationResult:
        t0 = time.perf_counter()
        grey, Ks = query_image(image, K, self.image_height)
        t1 = time.perf_counter()
        feats = self.encode(grey)
        encoder_ms = 1e3 * (time.perf_counter() - t1)
        res = self.localize_features(feats, Ks)
        res.timings["encoder_ms"] = encoder_ms
        res.inlier_px = to_image_pixels(res.inlier_px, image.shape[:2], grey.shape[:2])
        res.time_ms = 1e3 * (time.perf_counter() - t0)
        return res

    def localize_features(self, feats: torch.Tensor, Ks: np.ndarray,
                          heads: bool = True) -> LocalizationResult:
        """The pose from a query's features (`encode` of the image at `image_height`) and the K
        scaled to that height; time_ms and timings count this step only (encoder_ms 0).
        `heads` False: a map with a scene memory answers from its memory alone (the heads do
        not run where the memory finds no pose)."""
        t0 = time.perf_counter()
        pix = self.pixels(feats)
        timings = {"encoder_ms": 0.0, "head_ms": 0.0, "ransac_ms": 0.0}
        best, best_j = None, -1
        if self.memory is not None:
            t2 = time.perf_counter()
            xyz = self.memory_coords(feats)
            t3 = time.perf_counter()
            best, best_j = solve_pose(pix, xyz, Ks, self.solver), len(self.heads)
            timings["memory_ms"] = 1e3 * (t3 - t2)
            timings["ransac_ms"] += 1e3 * (time.perf_counter() - t3)
        if best is None or (not best.ok and heads):  # heads only where the memory found none
            t2 = time.perf_counter()
            coords = self.head_coords(feats)
            t3 = time.perf_counter()
            timings["head_ms"] = 1e3 * (t3 - t2)
            for j, xyz in enumerate(coords):
                res = solve_pose(pix, xyz, Ks, self.solver)
                if best is None or res.inliers > best.inliers:
                    best, best_j = res, j
            timings["ransac_ms"] += 1e3 * (time.perf_counter() - t3)
        total = 1e3 * (time.perf_counter() - t0)
        mask = best.inlier_mask
        inlier_px = pix[mask] if mask is not None and len(mask) == len(pix) else None
        return LocalizationResult(bool(best.ok), best.pose if best.ok else None, int(best.inliers),
                                  best.covariance if best.ok else None, total, timings, best_j,
                                  inlier_px)
