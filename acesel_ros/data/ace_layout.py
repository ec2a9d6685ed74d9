"""Read and write image-folder datasets in the ACE / DSAC* layout.

    FOLDER/rgb/NAME.(png|jpg|jpeg)   image
    FOLDER/poses/NAME.txt            4x4 camera-to-world, 4 lines of 4 numbers
    FOLDER/calibration/NAME.txt      one number (focal, principal point at the image centre) or 3x3 K
    FOLDER/depth/NAME.(npy|png)      optional: float32 metres, or uint16 millimetres (0 and 65535
                                     = unknown, as 7-Scenes; an integer .npy is millimetres too)

Files are paired by stem. A trailing type tag on a stem (`.color`, `.pose`, `.depth`, ...; the raw
7-Scenes naming `frame-000000.color.png` / `frame-000000.pose.txt`) is ignored for pairing, so
both `a.png` + `a.txt` and `a.color.png` + `a.pose.txt` pair. `Frame.name` is the image's stem.

Reading is lazy: text files and image headers are checked at read time (cheap); pixels and depth are
decoded by `Frame.load_image()` / `Frame.load_depth()`, which raise InputError naming the file.
Every pose file must have an image (an orphan pose is an error: it usually means misnamed files).
"""
from __future__ import annotations

import io
import math
from pathlib import Path

import cv2
import numpy as np

from ..core.atomic import write_bytes_atomic
from ..core.errors import InputError
from ..core.frames import Frame
from ..core.geometry import intrinsics, skew_free, valid_intrinsics
from ..io.depth import MILLIMETRES
from .depth_file import DEPTH_SUFFIXES, read_depth_file
from .image_file import IMAGE_SUFFIXES, ImageFile
from .imagesize import image_size
from .rigid_pose import check_rigid

METRES = 1.0  # the scale of an integer .npy depth (SPEC: a .npy holds metres)

_TAGS = (".color", ".rgb", ".image", ".pose", ".poses", ".calibration", ".calib", ".intrinsics",
         ".depth")


def holds_rgb(path, split: str = "train") -> bool:
    """The folder holds rgb/, or SPLIT/rgb/ (a SCENE folder)."""
    p = Path(path)
    return (p / "rgb").is_dir() or (p / split / "rgb").is_dir()


def is_ace_folder(path, split: str = "train") -> bool:
    """An ACE folder itself, or a SCENE with SPLIT/rgb/ (or with both train/ and test/)."""
    p = Path(path)
    return holds_rgb(p, split) or ((p / "train").is_dir() and (p / "test").is_dir())


def resolve_folder(path, split: str = "train") -> Path:
    """The ACE folder to read: `path` if it holds rgb/, else `path/split` (a SCENE folder)."""
    p = Path(path)
    if not p.is_dir():
        raise InputError(f"{p}: no such folder (expected an ACE-layout folder with rgb/, or a SCENE "
                         f"folder with train/ and test/)")
    if (p / "rgb").is_dir():
        return p
    sub = p / split
    if (sub / "rgb").is_dir():
        return sub
    if sub.is_dir():
        raise InputError(f"{sub}: no rgb/ folder in it")
    if (p / "train").is_dir() or (p / "test").is_dir():
        raise InputError(f"{p}: SCENE folder has no {split}/ folder")
    raise InputError(f"{p}: not an ACE-layout folder (expected rgb/ in it, or train/ and test/ "
                     f"holding rgb/, poses/, calibration/)")


def file_key(path: Path) -> str:
    """Pairing key: the stem without a trailing type tag (`frame-1.color` -> `frame-1`)."""
    stem = path.stem
    low = stem.lower()
    for tag in _TAGS:
        if low.endswith(tag) and len(stem) > len(tag):
            return stem[: -len(tag)]
    return stem


def _listing(folder: Path, suffixes) -> dict[str, Path]:
    """key -> file for the non-hidden files of `folder` with one of `suffixes` (case-insensitive)."""
    out: dict[str, Path] = {}
    for f in sorted(folder.iterdir()):
        if f.name.startswith(".") or not f.is_file() or f.suffix.lower() not in suffixes:
            continue
        key = file_key(f)
        if key in out:
            if f.suffix.lower() == ".npy" or out[key].suffix.lower() == ".npy":
                if f.suffix.lower() == ".npy":
                    out[key] = f
                continue
            raise InputError(f"{f}: two files for the same frame ({out[key].name} and {f.name})")
        out[key] = f
    return out


def read_numbers(path: Path) -> list[float]:
    """All whitespace/comma separated numbers of a small text file; InputError naming the file."""
    try:
        text = Path(path).read_text(encoding="utf-8", errors="strict")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read text file ({e})") from None
    out = []
    for tok in text.replace(",", " ").split():
        try:
            out.append(float(tok))
        except ValueError:
            raise InputError(f"{path}: '{tok[:20]}' is not a number") from None
    return out


def read_pose_file(path: Path) -> np.ndarray:
    """A 4x4 camera-to-world pose from a text file, validated as a finite rigid transform."""
    vals = read_numbers(path)
    if len(vals) != 16:
        raise InputError(f"{path}: pose must be 4 lines of 4 numbers (4x4), found {len(vals)} numbers")
    T = np.array(vals, dtype=np.float64).reshape(4, 4)
    if not np.all(np.isfinite(T)):
        raise InputError(f"{path}: pose contains non-finite values (nan/inf)")
    check_rigid(T, str(path), "pose")
    return T


def read_calibration_file(path: Path, image_path: Path) -> np.ndarray:
    """K from one focal length (principal point at the image centre) or a row-major 3x3 matrix."""
    vals = read_numbers(path)
    if len(vals) == 1:
        f = vals[0]
        if not math.isfinite(f) or f <= 0:
            raise InputError(f"{path}: focal length must be a positive number, got {f}")
        w, h = image_size(image_path)
        return intrinsics(f, f, w / 2.0, h / 2.0)
    if len(vals) == 9:
        K = skew_free(np.array(vals, dtype=np.float64).reshape(3, 3), str(path))
        if not valid_intrinsics(K):
            raise InputError(f"{path}: not a valid 3x3 K (need finite fx, fy > 0, last row "
                             f"0 0 1)")
        return K
    raise InputError(f"{path}: calibration must be one focal length or a 3x3 K (9 numbers), found "
                     f"{len(vals)} numbers")


def load_depth_file(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """HxW float32 metres (0 = unknown) from .npy metres or .png uint16 millimetres, checked
    against the image's `shape` (H, W). A .npy holds metres whatever its number type (an
    integer .npy is read as whole metres, never rescaled as millimetres)."""
    d = read_depth_file(path, METRES if path.suffix.lower() == ".npy" else MILLIMETRES)
    if d.shape != tuple(shape):
        raise InputError(f"{path}: depth is {d.shape[1]}x{d.shape[0]} but the image is "
                         f"{shape[1]}x{shape[0]}")
    return d


def _depth_loader(path: Path, size: tuple[int, int]):
    return lambda: load_depth_file(path, (size[1], size[0]))


def read_ace_folder(path, split: str = "train", require_poses: bool = True) -> list[Frame]:
    """Frames of an ACE-layout folder (or SCENE/split), sorted by name.

    With `require_poses=False` the poses/ folder is not read at all (pose = None), as when
    localizing a folder whose poses are ignored.
    """
    folder = resolve_folder(path, split)
    rgb_dir, pose_dir, cal_dir, depth_dir = (folder / n for n in ("rgb", "poses", "calibration",
                                                                   "depth"))
    images = _listing(rgb_dir, IMAGE_SUFFIXES)
    if not images:
        raise InputError(f"{rgb_dir}: no images (.png, .jpg, .jpeg) found")
    if not cal_dir.is_dir():
        raise InputError(f"{folder}: no calibration/ folder (one calibration/NAME.txt per image)")
    cals = _listing(cal_dir, (".txt",))
    poses: dict[str, Path] = {}
    if require_poses:
        if not pose_dir.is_dir():
            raise InputError(f"{folder}: no poses/ folder (one poses/NAME.txt per image)")
        poses = _listing(pose_dir, (".txt",))
        orphans = sorted(set(poses) - set(images))
        if orphans:
            raise InputError(f"{poses[orphans[0]]}: pose file has no image in {rgb_dir} "
                             f"({len(orphans)} such pose file(s))")
    depths: dict[str, Path] = {}
    if depth_dir.is_dir():
        depths = _listing(depth_dir, DEPTH_SUFFIXES)
        if depths and not set(depths) & set(images):
            raise InputError(f"{depth_dir}: no depth file matches an image name in {rgb_dir}")

    frames = []
    for key, img_path in images.items():
        if key not in cals:
            raise InputError(f"{img_path}: no calibration file for it in {cal_dir}")
        pose = None
        if require_poses:
            if key not in poses:
                raise InputError(f"{img_path}: no pose file for it in {pose_dir}")
            pose = read_pose_file(poses[key])
        size = image_size(img_path)
        K = read_calibration_file(cals[key], img_path)
        load_depth = _depth_loader(depths[key], size) if key in depths else None
        frames.append(Frame(name=img_path.stem, K=K, pose=pose,
                            load_image=ImageFile(img_path, *size),
                            load_depth=load_depth, source=str(img_path)))
    frames.sort(key=lambda fr: fr.name)
    return frames


def _check_name(name: str) -> None:
    if not name or name in (".", "..") or "/" in name or "\\" in name or name.startswith("."):
        raise InputError(f"frame name '{name}' cannot be used as a file name")


def write_ace_folder(frames: list[Frame], out_dir, split: str | None = None) -> Path:
    """Write frames as an ACE-layout folder (`out_dir`, or `out_dir/split`); returns that folder.

    rgb/NAME.png (lossless), poses/NAME.txt (%.9f; skipped when pose is None), calibration/NAME.txt
    (3x3 K, round-trip precision), depth/NAME.npy (float32 metres) when the frame has depth.
    Each file is written atomically.
    """
    folder = Path(out_dir) / split if split else Path(out_dir)
    names = [fr.name for fr in frames]
    for n in names:
        _check_name(n)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})[0]
        raise InputError(f"frame name '{dup}' occurs more than once")
    for sub in ("rgb", "poses", "calibration"):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    for fr in frames:
        img = np.asarray(fr.load_image())
        if img.dtype != np.uint8 or not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] in (1, 3))):
            raise InputError(f"{fr.source or fr.name}: image must be uint8 grey or RGB, got "
                             f"{img.dtype} {img.shape}")
        enc = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 and img.shape[2] == 3 else img
        ok, buf = cv2.imencode(".png", enc)
        if not ok:
            raise InputError(f"{fr.source or fr.name}: cannot encode image as PNG")
        write_bytes_atomic(folder / "rgb" / f"{fr.name}.png", buf.tobytes())

        K = np.asarray(fr.K, dtype=np.float64).reshape(3, 3)
        write_bytes_atomic(folder / "calibration" / f"{fr.name}.txt",
                      "".join(" ".join(f"{v:.17g}" for v in row) + "\n" for row in K).encode())
        if fr.pose is not None:
            T = np.asarray(fr.pose, dtype=np.float64).reshape(4, 4)
            write_bytes_atomic(folder / "poses" / f"{fr.name}.txt",
                          "".join(" ".join(f"{v:.9f}" for v in row) + "\n" for row in T).encode())
        depth = fr.load_depth() if fr.load_depth is not None else None
        if depth is not None:
            (folder / "depth").mkdir(exist_ok=True)
            bio = io.BytesIO()
            np.save(bio, np.asarray(depth, dtype=np.float32), allow_pickle=False)
            write_bytes_atomic(folder / "depth" / f"{fr.name}.npy", bio.getvalue())
    return folder
