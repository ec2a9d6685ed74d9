"""Photographs and game textures from Debian packages, for encoder pretraining only.

Never needed at run time, in tests or by the evaluation scenes (which keep to
`textures.HELD_OUT_PHOTOS`). Install them with `scripts/install_textures.sh`:

- gnome-backgrounds (/usr/share/backgrounds/gnome; CC-BY-SA 3.0 and others, see its copyright file)
- mate-backgrounds (/usr/share/backgrounds/mate; GPL-2+, CC-BY-SA 4.0)
- plasma-workspace-wallpapers (/usr/share/wallpapers; GPL-2+)
- openarena-081-textures (/usr/share/games/openarena/baseoa/*.pk3, zip archives; GPL-2+)

Every image is read once, turned grey and shrunk to at most `MAX_SIDE` pixels; images
smaller than `MIN_SIDE` (icons, light masks) are skipped.
"""
from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

PACKAGES = ("gnome-backgrounds", "mate-backgrounds", "plasma-workspace-wallpapers", "openarena-081-textures")
FOLDERS = (Path("/usr/share/backgrounds"), Path("/usr/share/wallpapers"))
ARCHIVES = Path("/usr/share/games/openarena/baseoa")
IMAGE_EXT = (".jpg", ".jpeg", ".png", ".webp", ".tga")
MAX_SIDE = 512
MIN_SIDE = 64


@dataclass(frozen=True)
class Entry:
    source: str  # a file path, or the path of a zip archive
    member: str = ""  # the file inside the archive ("" for plain files)

    @property
    def name(self) -> str:
        return f"{self.source}:{self.member}" if self.member else self.source


def _wallpaper_files(root: Path) -> list[Path]:
    """Image files under root; of a KDE wallpaper package (contents/images/WxH.*) only the
    largest size, and never its screenshot."""
    out, seen = [], set()
    for f in sorted(root.rglob("*")):
        if not f.is_file() or f.suffix.lower() not in IMAGE_EXT or f.stem == "screenshot":
            continue
        if f.parent.name == "images" and f.parent.parent.name == "contents":
            pkg = f.parent.parent.parent
            if pkg in seen:
                continue
            seen.add(pkg)
            f = max((g for g in f.parent.iterdir() if g.suffix.lower() in IMAGE_EXT),
                    key=lambda g: g.stat().st_size)
        out.append(f)
    return out


def discover(folders=FOLDERS, archives: Path = ARCHIVES) -> list[Entry]:
    """Every usable image the installed packages provide (sorted, so a seed picks the same one)."""
    entries = [Entry(str(f)) for root in folders if Path(root).is_dir() for f in _wallpaper_files(Path(root))]
    if Path(archives).is_dir():
        for pk3 in sorted(Path(archives).glob("*.pk3")):
            try:
                with zipfile.ZipFile(pk3) as z:
                    names = sorted(n for n in z.namelist() if n.lower().endswith(IMAGE_EXT))
            except (OSError, zipfile.BadZipFile):
                continue
            entries += [Entry(str(pk3), n) for n in names]
    return entries


def _decode(data: bytes) -> np.ndarray | None:
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as im:
            im.draft("L", (MAX_SIDE, MAX_SIDE))  # JPEG: decode at reduced size directly
            return np.asarray(im.convert("L"))
    except Exception:  # noqa: BLE001 - a broken file in a package is skipped, not fatal
        return None


@lru_cache(maxsize=4096)
def load(entry: Entry) -> np.ndarray | None:
    """The image as uint8 grey, at most MAX_SIDE px; None if unreadable or too small."""
    import cv2

    if entry.member:
        with zipfile.ZipFile(entry.source) as z:
            data = z.read(entry.member)
    else:
        data = Path(entry.source).read_bytes()
    img = _decode(data)
    if img is None or min(img.shape) < MIN_SIDE or float(img.std()) < 4.0:
        return None
    s = MAX_SIDE / max(img.shape)
    if s < 1:
        img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


@lru_cache(maxsize=1)
def available() -> tuple[Entry, ...]:
    return tuple(discover())


def package_photo(rng: np.random.Generator) -> np.ndarray | None:
    """A random package image as float32 grey [0, 1] (None when no package is installed)."""
    entries = available()
    for _ in range(8):
        if not entries:
            return None
        img = load(entries[int(rng.integers(0, len(entries)))])
        if img is not None:
            x = img.astype(np.float32)
            return (x - x.min()) / max(1e-6, float(x.max() - x.min()))
    return None
