"""Read an LLFF capture (`poses_bounds.npy` beside `images*/`) as frames (docs/reference.md,
"Captures").

    FOLDER/poses_bounds.npy   N x 17 float array, one row per image
    FOLDER/images/ or FOLDER/images_K/   the images (images_8/ = an 8x downscale)

Each row is a 3 x 5 matrix `[R | t | (h, w, f)]`, row-major, then two depth bounds (near, far; not
used). `[R | t]` is camera-to-world with rotation columns [down, right, back]; frames carry OpenCV
axes [right, down, forward]: x = column 1, y = column 0, z = -column 2, t unchanged. Units are
the capture's own. `(h, w, f)` are the height, width and focal (pixels) of the images the poses
were computed for (usually the full-resolution photos); the focal is scaled by the present
image's height / h, and the principal point is the image centre (LLFF assumes a centred,
undistorted pinhole camera).

Image folder: `images/` when it holds images, else the `images_K/` with the smallest K. Images
(.png, .jpg, .jpeg) are matched to rows in sorted name order; a count mismatch is an error.
`Frame.name` is the image's stem.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..core.errors import InputError
from ..core.frames import Frame
from ..core.geometry import intrinsics, is_rigid, make_pose
from .image_file import IMAGE_SUFFIXES, ImageFile
from .imagesize import image_size
from .rigid_pose import RIGID_TOL

POSES_BOUNDS = "poses_bounds.npy"
_IMAGE_DIR = re.compile(r"^images(?:_(\d+))?$")


def _images_in(folder: Path) -> list[Path]:
    return sorted((f for f in folder.iterdir()
                   if f.is_file() and not f.name.startswith(".") and f.suffix.lower() in IMAGE_SUFFIXES),
                  key=lambda f: f.name)


def image_folder(folder: Path) -> Path:
    """images/ when it holds images, else the images_K/ (holding images) with the smallest K."""
    cands = []
    for d in folder.iterdir():
        m = _IMAGE_DIR.match(d.name)
        if m and d.is_dir():
            cands.append((int(m.group(1) or 1), d.name, d))
    for _k, _name, d in sorted(cands):
        if _images_in(d):
            return d
    raise InputError(f"{folder}: {POSES_BOUNDS} but no images/ or images_K/ folder holding images "
                     f"(.png, .jpg, .jpeg) beside it")


def llff_to_opencv(R_llff: np.ndarray) -> np.ndarray:
    """Rotation columns [down, right, back] -> OpenCV [right, down, forward]."""
    R = np.asarray(R_llff, dtype=np.float64)
    return np.stack([R[:, 1], R[:, 0], -R[:, 2]], axis=1)


def read_poses_bounds(path: Path) -> np.ndarray:
    """The N x 17 array of a poses_bounds.npy; InputError naming the file otherwise."""
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: cannot read as a numpy array ({' '.join(str(e).split())[:120]})") \
            from None
    if a.ndim != 2 or a.shape[1] != 17 or a.shape[0] == 0 or not np.issubdtype(a.dtype, np.number):
        raise InputError(f"{path}: expected an N x 17 array ([R | t | (h, w, f)] as 3x5, then two "
                         f"depth bounds), got {a.dtype} array of shape {a.shape}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a[:, :15])):
        row = int(np.nonzero(~np.all(np.isfinite(a[:, :15]), axis=1))[0][0])
        raise InputError(f"{path}: row {row} holds non-finite pose values")
    return a


def read_llff(folder) -> list[Frame]:
    """Frames (OpenCV camera-to-world poses, pinhole K) of an LLFF capture folder, sorted by name."""
    folder = Path(folder)
    npy = folder / POSES_BOUNDS
    if not npy.is_file():
        raise InputError(f"{folder}: no {POSES_BOUNDS} in it")
    rows = read_poses_bounds(npy)
    img_dir = image_folder(folder)
    images = _images_in(img_dir)
    if len(images) != len(rows):
        raise InputError(f"{img_dir}: {len(images)} images but {npy} has {len(rows)} poses "
                         f"(images are matched to rows in sorted order)")
    stems = [p.stem for p in images]
    dup = next((n for n in stems if stems.count(n) > 1), None)
    if dup is not None:
        raise InputError(f"{img_dir}: two images named {dup} (one image per stem)")
    frames = []
    for i, (row, img_path) in enumerate(zip(rows, images)):
        where = f"{npy}: row {i} ({img_path.name})"
        M = row[:15].reshape(3, 5)
        h, w, f = M[:, 4]
        if h <= 0 or w <= 0 or f <= 0:
            raise InputError(f"{where}: (h, w, f) must be positive, got ({h:g}, {w:g}, {f:g})")
        T = make_pose(llff_to_opencv(M[:, :3]), M[:, 3])
        if not is_rigid(T, tol=RIGID_TOL):
            raise InputError(f"{where}: rotation is not orthonormal with det +1")
        W, H = image_size(img_path)
        s = H / h
        if abs(W - w * s) > max(1.0, 0.005 * W):
            raise InputError(f"{where}: image is {W}x{H}, not a rescale of the recorded {w:g}x{h:g}")
        K = intrinsics(f * s, f * s, W / 2.0, H / 2.0)
        frames.append(Frame(name=img_path.stem, K=K, pose=T, load_image=ImageFile(img_path, W, H),
                            load_depth=None, source=str(img_path)))
    frames.sort(key=lambda fr: fr.name)
    return frames

