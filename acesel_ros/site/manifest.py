"""A site folder and its manifest, `site.json`:

    SITE/site.json                 the manifest: format, encoder, partition, the cells
    SITE/cells/c000.acesel ...     one ordinary map per cell
    SITE/cells/c000.pooled.safetensors ...  its own frames' pooled features (site/pooled.py)
    SITE/retrieval.safetensors     global descriptors of the mapping frames
    SITE/partition.png             the cells and the camera positions, top view

A site is untrusted input like a map: `read_site` checks every field before anything uses it
(paths relative and inside the folder, symlinks included; at most MAX_CELLS cells with unique
names; finite numbers; known status, format and version) and `check_site` also runs the map
checks on every finished cell. A refusal is a SiteFormatError of one line naming the file, the
cell and the field.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path, PurePosixPath
from typing import Optional

from .. import __version__
from ..core.atomic import write_text_atomic
from ..core.config import partition_config
from ..core.errors import ConfigError, InputError
from ..core.mapcheck import CheckedMap, check_map

SITE_FORMAT = "acesel-site"
SITE_FORMAT_VERSION = 1
SITE_FILE = "site.json"
RETRIEVAL_FILE = "retrieval.safetensors"  # site/retrieval_file.py
MAX_CELLS = 100_000  # in the manifest and in the retrieval file
MAX_SITE_BYTES = 1 << 30  # site.json larger than this is refused before it is read
STATUSES = ("done", "failed", "pending")
_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")
_SHA256 = re.compile(r"[0-9a-f]{64}")
_MAX_TEXT = 4096  # longest path, frame name, error or version string


class SiteFormatError(InputError):
    """A site folder or its manifest is refused (one line: file, cell, field)."""


@dataclass(frozen=True)
class SiteCell:
    """One cell of a site: its map (a path relative to the site folder), its status, its frames
    (core and overlap) and those of its own, their digest, and where its cameras are."""
    name: str
    map: str
    status: str
    frames: tuple[str, ...]
    core_frames: tuple[str, ...]
    frames_sha256: str
    centre: tuple[float, float, float]
    bounds_min: tuple[float, float, float]
    bounds_max: tuple[float, float, float]
    error: str = ""  # one line, only when failed
    time_s: Optional[float] = None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["frames"], d["core_frames"] = list(self.frames), list(self.core_frames)
        for key in ("centre", "bounds_min", "bounds_max"):
            d[key] = list(d[key])
        if not self.error:
            del d["error"]
        if self.time_s is None:
            del d["time_s"]
        return d


@dataclass(frozen=True)
class SiteManifest:
    """The manifest. `folder` is where it was read from (None for one not yet written);
    `config` the mapping configuration of the cells (informational; a resumed run compares it)."""
    encoder_sha256: str
    preset: str
    partition: dict
    cells: tuple[SiteCell, ...]
    retrieval: Optional[str] = RETRIEVAL_FILE
    config: dict = field(default_factory=dict)
    acesel_version: str = __version__
    format_version: int = SITE_FORMAT_VERSION
    folder: Optional[Path] = field(default=None, compare=False)

    def cell(self, name: str) -> SiteCell:
        for c in self.cells:
            if c.name == name:
                return c
        raise KeyError(name)

    def map_path(self, cell: SiteCell) -> Path:
        """The cell's map file (inside `folder`)."""
        return Path(self.folder) / cell.map

    def to_dict(self) -> dict:
        out = {"format": SITE_FORMAT, "format_version": self.format_version,
               "acesel_version": self.acesel_version, "encoder_sha256": self.encoder_sha256,
               "preset": self.preset, "partition": dict(self.partition)}
        if self.retrieval is not None:
            out["retrieval"] = self.retrieval
        if self.config:
            out["config"] = self.config
        out["cells"] = [c.to_dict() for c in self.cells]
        return out


def is_site(path) -> bool:
    """Whether `path` is a site folder (a folder holding site.json)."""
    p = Path(path)
    return p.is_dir() and (p / SITE_FILE).is_file()


def site_file(path) -> Path:
    """site.json of the site folder `path` (or `path` itself when it names site.json)."""
    p = Path(path)
    return p if p.name == SITE_FILE and not p.is_dir() else p / SITE_FILE


def write_site(path, manifest: SiteManifest) -> None:
    """Write `manifest` as the site.json of the folder `path` (atomically)."""
    folder = Path(path)
    folder.mkdir(parents=True, exist_ok=True)
    text = json.dumps(manifest.to_dict(), indent=1, allow_nan=False)
    write_text_atomic(folder / SITE_FILE, text + "\n")


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class _Checker:
    """Field checks of one manifest; every refusal names the file, the cell and the field."""

    def __init__(self, label: str, root: Path):
        self.label, self.root, self.where = label, root, ""

    def fail(self, name: str, value, reason: str):
        raise SiteFormatError(f"{self.label}: {self.where}{name} {_show(value)} {reason}")

    def text(self, d: dict, name: str, pattern: Optional[re.Pattern] = None, optional=False):
        if name not in d and optional:
            return None
        v = d.get(name)
        if not isinstance(v, str) or not v or len(v) > _MAX_TEXT or "\x00" in v:
            self.fail(name, v, "is not a non-empty string")
        if pattern is not None and not pattern.fullmatch(v):
            self.fail(name, v, f"does not match {pattern.pattern}")
        return v

    def path(self, d: dict, name: str) -> str:
        """A relative path inside the site folder (no '..', not absolute, no symlink out)."""
        v = self.text(d, name)
        p = PurePosixPath(v)
        if "\\" in v or p.is_absolute() or ".." in p.parts or v.startswith("~") or not p.parts:
            self.fail(name, v, "must be a relative path inside the site folder")
        root = self.root.resolve()
        if not (root / p).resolve().is_relative_to(root):
            self.fail(name, v, "leads out of the site folder (through a symlink)")
        return v

    def point(self, d: dict, name: str) -> tuple[float, float, float]:
        v = d.get(name)
        if (not isinstance(v, list) or len(v) != 3
                or not all(type(x) in (int, float) and math.isfinite(x) for x in v)):
            self.fail(name, v, "is not a list of 3 finite numbers")
        return tuple(float(x) for x in v)

    def names(self, d: dict, name: str) -> tuple[str, ...]:
        v = d.get(name)
        if not isinstance(v, list) or not v or not all(
                isinstance(s, str) and 0 < len(s) <= _MAX_TEXT for s in v):
            self.fail(name, v if not isinstance(v, list) else f"list of {len(v)}",
                      "is not a non-empty list of frame names")
        if len(set(v)) != len(v):
            self.fail(name, sorted({s for s in v if v.count(s) > 1})[0], "occurs twice")
        return tuple(v)


def _cell(ck: _Checker, d) -> SiteCell:
    if not isinstance(d, dict):
        ck.fail("cell", d, "is not a JSON object")
    name = ck.text(d, "name", _NAME)
    ck.where = f"cell {name}: "
    status = d.get("status")
    if status not in STATUSES:
        ck.fail("status", status, f"is not one of {', '.join(STATUSES)}")
    frames, core = ck.names(d, "frames"), ck.names(d, "core_frames")
    outside = set(core) - set(frames)
    if outside:
        ck.fail("core_frames", sorted(outside)[0], "is not among the cell's frames")
    lo, hi = ck.point(d, "bounds_min"), ck.point(d, "bounds_max")
    if any(a > b for a, b in zip(lo, hi)):
        ck.fail("bounds_min", list(lo), f"exceeds bounds_max {list(hi)}")
    error = d.get("error", "")
    if not isinstance(error, str) or len(error) > _MAX_TEXT or "\n" in error:
        ck.fail("error", error, "is not a one-line string")
    time_s = d.get("time_s")
    if time_s is not None and (type(time_s) not in (int, float) or not math.isfinite(time_s)
                               or time_s < 0):
        ck.fail("time_s", time_s, "is not a finite number of seconds")
    cell = SiteCell(name=name, map=ck.path(d, "map"), status=status, frames=frames,
                    core_frames=core, frames_sha256=ck.text(d, "frames_sha256", _SHA256),
                    centre=ck.point(d, "centre"), bounds_min=lo, bounds_max=hi, error=error,
                    time_s=None if time_s is None else float(time_s))
    if status == "done" and not (ck.root / cell.map).is_file():
        ck.fail("map", cell.map, "is not a file (the cell is marked done)")
    return cell


def read_site(path) -> SiteManifest:
    """The manifest of the site folder `path` (or of `path` = its site.json), every field checked
    (not the cell maps: `check_site`). Raises SiteFormatError naming file, cell and field."""
    file = site_file(path)
    label, root = str(file), file.parent
    if not file.is_file():
        raise SiteFormatError(f"{root}: not a site folder (no {SITE_FILE})")
    size = file.stat().st_size
    if size > MAX_SITE_BYTES:
        raise SiteFormatError(f"{label}: {size} bytes, more than a manifest may hold ({MAX_SITE_BYTES})")
    try:
        top = json.loads(file.read_bytes())
    except (ValueError, RecursionError):
        raise SiteFormatError(f"{label}: not valid JSON") from None
    ck = _Checker(label, root)
    if not isinstance(top, dict):
        ck.fail("manifest", type(top).__name__, "is not a JSON object")
    if top.get("format") != SITE_FORMAT:
        ck.fail("format", top.get("format"), f"is not {SITE_FORMAT!r}; not an acesel site")
    if type(top.get("format_version")) is not int or top["format_version"] != SITE_FORMAT_VERSION:
        ck.fail("format_version", top.get("format_version"),
                f"is not {SITE_FORMAT_VERSION}, the version this acesel_ros reads")
    sha = ck.text(top, "encoder_sha256", _SHA256)
    partition = top.get("partition")
    if not isinstance(partition, dict):
        ck.fail("partition", partition, "is not a JSON object")
    try:
        partition_config(**partition)
    except (ConfigError, TypeError) as e:
        ck.fail("partition", partition, f"is refused ({e})")
    config = top.get("config", {})
    if not isinstance(config, dict):
        ck.fail("config", config, "is not a JSON object")
    cells = top.get("cells")
    if not isinstance(cells, list) or not cells:
        ck.fail("cells", cells if not isinstance(cells, list) else "[]", "is not a non-empty list")
    if len(cells) > MAX_CELLS:
        ck.fail("cells", f"list of {len(cells)}", f"holds more than {MAX_CELLS} cells")
    parsed, names, maps = [], set(), set()
    for d in cells:
        ck.where = ""
        cell = _cell(ck, d)
        if cell.name in names:
            ck.fail("name", cell.name, "occurs twice")
        if cell.map in maps:
            ck.fail("map", cell.map, "is the map of another cell too")
        names.add(cell.name)
        maps.add(cell.map)
        parsed.append(cell)
    ck.where = ""
    retrieval = ck.path(top, "retrieval") if top.get("retrieval") is not None else None
    return SiteManifest(encoder_sha256=sha, preset=ck.text(top, "preset"), partition=partition,
                        cells=tuple(parsed), retrieval=retrieval, config=config,
                        acesel_version=ck.text(top, "acesel_version"),
                        format_version=SITE_FORMAT_VERSION, folder=root)


def check_cell_map(manifest: SiteManifest, cell: SiteCell) -> CheckedMap:
    """The cell's map through the map checks (made with the site's encoder); a refusal names
    the site, the cell and the map."""
    try:
        return check_map(manifest.map_path(cell), encoder_sha256=manifest.encoder_sha256)
    except InputError as e:
        raise SiteFormatError(f"{site_file(manifest.folder)}: cell {cell.name}: map {cell.map}: {e}") from None


def check_site(path, encoder_sha256: Optional[str] = None) -> SiteManifest:
    """`read_site`, then the map checks on every finished cell's map; with `encoder_sha256`,
    the site must have been made with that encoder."""
    manifest = read_site(path)
    if encoder_sha256 is not None and manifest.encoder_sha256 != encoder_sha256:
        raise SiteFormatError(f"{site_file(manifest.folder)}: encoder_sha256 "
                              f"{manifest.encoder_sha256[:8]}… is not the loaded encoder's "
                              f"{encoder_sha256[:8]}…; pass the encoder that made the site")
    for cell in manifest.cells:
        if cell.status == "done":
            check_cell_map(manifest, cell)
    return manifest
