"""A map file is untrusted input: the one check every loader runs before using a map.

`check_map` reads the safetensors header (no tensor data yet), checks that the header accounts
for every byte of the file, checks every metadata field's type and bounds, derives from the
modules themselves (`maplayout`, on the meta device) which tensors those fields imply and
compares names, shapes and dtypes with the header, and only then reads the tensors and checks
that every value is finite. Nothing is built and no buffer is sized from a field before it
passed. A failure is a MapFormatError of one line naming the file, the field and its value.
The bounds below are the documented ones (docs/method.md, "Map file").
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Mapping, Optional

import torch

from . import mapfile
from .config import HEAD_BLOCKS, HEAD_WIDTH, IMAGE_HEIGHT, MEMORY_ROWS, NUM_HEADS
from .encoder import ARCHS, CHANNELS
from .errors import MapFormatError
from .maplayout import (ATTENTION_PREFIX, CENTRE, HeadShape, TensorSpec, attention_specs,
                        dtype_code, head_prefix, head_specs)
from .scene_memory import PREFIX as MEMORY_PREFIX, memory_specs

MAP_FORMAT = "acesel-map"  # the metadata's "format"

# inclusive bounds of the integer fields; those of image_height, head_width, head_blocks,
# num_heads and memory_rows are core/config.py's, which a mapping run is held to as well
MEMORY_DIMS = (1, CHANNELS)

_SHA256 = re.compile(r"[0-9a-f]{64}")


@dataclass(frozen=True)
class MapInfo:
    """What a checked map is: every field the engine relies on, typed and within bounds."""
    path: str
    file_bytes: int
    format_version: int
    encoder_sha256: str
    encoder_arch: str
    image_height: int
    head: HeadShape  # width and residual blocks of every head
    num_heads: int
    centres: tuple[tuple[float, float, float], ...]  # each head's scene centre (its tensor)
    cluster_centres: tuple[tuple[float, float, float], ...]  # k-means centres, one per head
    has_attention: bool
    memory_rows: int = 0  # rows of the scene memory (0: the map has none)
    memory_dims: int = 0


@dataclass(frozen=True)
class CheckedMap:
    """A map that passed `check_map`: its description, its tensors (as stored) and the full
    metadata (training config and summary included; informational)."""
    info: MapInfo
    tensors: Mapping[str, torch.Tensor]
    metadata: Mapping


def _show(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _int_field(label: str, meta: dict, name: str, bounds: tuple[int, int]) -> int:
    lo, hi = bounds
    if name not in meta:
        raise MapFormatError(f"{label}: metadata has no {name} (expected an int in [{lo}, {hi}])")
    v = meta[name]
    if type(v) is not int:
        raise MapFormatError(f"{label}: {name} {_show(v)} is not an int "
                             f"(expected an int in [{lo}, {hi}])")
    if not lo <= v <= hi:
        raise MapFormatError(f"{label}: {name} {v} is out of range (expected an int in "
                             f"[{lo}, {hi}])")
    return v


def _finite(x) -> bool:
    """A JSON number that is a finite float (bools and ints too large for a float are not)."""
    if type(x) is int:
        return abs(x) <= 2 ** 1000
    return type(x) is float and math.isfinite(x)


def _point(v) -> Optional[tuple[float, float, float]]:
    if not isinstance(v, list) or len(v) != 3 or not all(_finite(x) for x in v):
        return None
    return (float(v[0]), float(v[1]), float(v[2]))


def _fields(label: str, meta: dict) -> dict:
    """The metadata fields the engine relies on, checked; a dict of MapInfo keyword values."""
    if meta.get("format") != MAP_FORMAT:
        raise MapFormatError(f"{label}: format {_show(meta.get('format'))}, expected "
                             f"{MAP_FORMAT!r}; not an acesel map")
    sha = meta["encoder_sha256"]  # a non-empty str: mapfile.map_metadata checked it
    if not _SHA256.fullmatch(sha):
        raise MapFormatError(f"{label}: encoder_sha256 {_show(sha)} is not 64 lowercase hex "
                             f"digits")
    arch = meta.get("encoder_arch")
    if arch not in ARCHS:
        raise MapFormatError(f"{label}: encoder_arch {_show(arch)} is not one of "
                             f"{', '.join(sorted(ARCHS))}")
    out = {"format_version": meta["format_version"], "encoder_sha256": sha, "encoder_arch": arch,
           "image_height": _int_field(label, meta, "image_height", IMAGE_HEIGHT),
           "head": HeadShape(width=_int_field(label, meta, "head_width", HEAD_WIDTH),
                             blocks=_int_field(label, meta, "head_blocks", HEAD_BLOCKS)),
           "num_heads": _int_field(label, meta, "num_heads", NUM_HEADS)}
    clusters = meta.get("cluster_centres")
    points = [_point(c) for c in clusters] if isinstance(clusters, list) else [None]
    if len(points) != out["num_heads"] or None in points:
        raise MapFormatError(f"{label}: cluster_centres {_show(clusters)} is not a list of "
                             f"num_heads ({out['num_heads']}) finite [x, y, z] points")
    out["cluster_centres"] = tuple(points)
    out["memory_rows"] = _int_field(label, meta, "memory_rows", MEMORY_ROWS) if "memory_rows" in meta else 0
    out["memory_dims"] = (_int_field(label, meta, "memory_dims", MEMORY_DIMS) if out["memory_rows"] else 0)
    for name in ("config", "summary"):
        if name in meta and not isinstance(meta[name], dict):
            raise MapFormatError(f"{label}: {name} {_show(meta[name])} is not a JSON object")
    return out


def _expected(fields: dict, attention: bool) -> dict[str, TensorSpec]:
    specs = head_specs(fields["head"], fields["num_heads"])
    if attention:
        specs += attention_specs()
    if fields["memory_rows"]:
        specs += [TensorSpec(name, shape, dtype_code(dtype)) for name, (shape, dtype) in
                  memory_specs(fields["memory_rows"], fields["memory_dims"], CHANNELS).items()]
    return {s.name: s for s in specs}


def _implied_by(fields: dict, name: str) -> str:
    """Who says what shape tensor `name` must have, as the subject of "imply"."""
    if name.startswith(ATTENTION_PREFIX):
        return "the attention network's layers imply"
    if name.startswith(MEMORY_PREFIX):
        return f"memory_rows {fields['memory_rows']}, memory_dims {fields['memory_dims']} imply"
    h = fields["head"]
    return f"head_width {h.width}, head_blocks {h.blocks} imply"


def _compare(label: str, fields: dict, expected: dict[str, TensorSpec],
             found: Mapping[str, tuple[str, tuple[int, ...]]]) -> None:
    """Names, then dtypes and shapes of `found` (name -> (dtype code, shape)) against
    `expected`; MapFormatError naming the first tensor that differs."""
    h = fields["head"]
    layout = f"num_heads {fields['num_heads']}, head_width {h.width}, head_blocks {h.blocks}"
    if fields["memory_rows"]:
        layout += f", memory_rows {fields['memory_rows']}, memory_dims {fields['memory_dims']}"
    missing = sorted(set(expected) - set(found))
    if missing:
        raise MapFormatError(
            f"{label}: tensor {missing[0]} is missing ({len(missing)} of the {len(expected)} "
            f"tensors that {layout} imply)")
    extra = sorted(set(found) - set(expected))
    if extra:
        raise MapFormatError(
            f"{label}: unexpected tensor {_show(extra[0])} ({layout} imply no such tensor; "
            f"{len(extra)} unexpected in all)")
    for name, spec in expected.items():
        dtype, shape = found[name]
        if dtype != spec.dtype:
            raise MapFormatError(f"{label}: tensor {name} has dtype {dtype}, expected "
                                 f"{spec.dtype}")
        if tuple(shape) != spec.shape:
            raise MapFormatError(f"{label}: tensor {name} has shape {list(shape)}, but "
                                 f"{_implied_by(fields, name)} {list(spec.shape)}")


def check_map(path, encoder_sha256: Optional[str] = None) -> CheckedMap:
    """Read and check the map at `path` (made with the encoder whose sha256 is
    `encoder_sha256`, when given). Raises MapFormatError (one line: file, field, value)."""
    header = mapfile.read_header(path, "map file", MapFormatError)
    label = header.label
    meta = mapfile.map_metadata(header, encoder_sha256)
    fields = _fields(label, meta)
    has_attention = any(k.startswith(ATTENTION_PREFIX) for k in header.tensors)
    expected = _expected(fields, has_attention)
    _compare(label, fields, expected,
             {k: (e.dtype, e.shape) for k, e in header.tensors.items()})
    tensors = mapfile.read_data(header, MapFormatError)
    _compare(label, fields, expected,  # the data as safetensors parsed it
             {k: (dtype_code(t.dtype), tuple(t.shape)) for k, t in tensors.items()})
    for name in expected:
        bad = int((~torch.isfinite(tensors[name])).sum())
        if bad:
            raise MapFormatError(f"{label}: tensor {name} holds non-finite values (NaN or "
                                 f"inf): {bad} of {tensors[name].numel()}")
    centres = tuple(tuple(float(x) for x in tensors[head_prefix(j) + CENTRE].tolist())
                    for j in range(fields["num_heads"]))
    info = MapInfo(path=str(path), file_bytes=header.file_bytes, centres=centres,
                   has_attention=has_attention, **fields)
    return CheckedMap(info, tensors, meta)
