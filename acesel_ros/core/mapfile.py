"""Map and weights files: safetensors (tensors + a JSON header), never pickle
(docs/reference.md, "Map file").

A map file is a safetensors file whose metadata holds one key, "acesel", a JSON object with at
least "format_version" (FORMAT_VERSION) and "encoder_sha256" (see `weights_sha256`) besides
whatever the trainer records (sampling and training settings, scene centre, cluster centres).
Files are serialised in memory and written with `atomic.write_bytes_atomic`: a failed save
leaves nothing behind.
Loading reads and checks the header first (its tensors must tile the data exactly, and the data
must end where the file ends) before any tensor data is read, so that a bad file is refused with
one line naming it (MapFormatError for maps, InputError for weights files). This module knows
the container only; what a map's fields and tensors must be is `mapcheck`'s.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Mapping, Optional

import torch
from safetensors.torch import load as _st_load
from safetensors.torch import save as _st_save

from .atomic import write_bytes_atomic
from .errors import InputError, MapFormatError

FORMAT_VERSION = 1
METADATA_KEY = "acesel"
_MAX_HEADER = 100 * 1024 * 1024  # safetensors' own limit on the JSON header


def weights_sha256(tensors: dict[str, torch.Tensor]) -> str:
    """sha256 (hex) over the tensors sorted by name: name, dtype, shape and raw bytes of each.

    Independent of device, memory layout and dict order; used as the encoder's identity.
    """
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().to("cpu").contiguous()
        data = t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b""
        head = json.dumps([name, str(t.dtype).replace("torch.", ""), list(t.shape), len(data)])
        h.update(head.encode() + b"\n")
        h.update(data)
    return h.hexdigest()



def save_tensors(path, tensors: dict[str, torch.Tensor],
                 metadata: Optional[dict[str, str]] = None) -> None:
    """Write `tensors` (and string metadata) as a safetensors file at `path`, atomically."""
    if metadata is not None and not all(isinstance(k, str) and isinstance(v, str)
                                        for k, v in metadata.items()):
        raise TypeError("safetensors metadata must map str to str")
    flat = {}
    for name, t in tensors.items():
        if not isinstance(name, str) or not isinstance(t, torch.Tensor):
            raise TypeError(f"tensor {name!r}: expected a str name and a torch.Tensor, "
                            f"got {type(t).__name__}")
        flat[name] = t.detach().to("cpu", copy=True).contiguous()  # copies: no shared storage
    write_bytes_atomic(Path(path), _st_save(flat, metadata))


Tensors = dict[str, torch.Tensor]

# bytes per element of each safetensors dtype code
DTYPE_BYTES = {"BOOL": 1, "U8": 1, "I8": 1, "F8_E5M2": 1, "F8_E4M3": 1, "I16": 2, "U16": 2,
               "F16": 2, "BF16": 2, "I32": 4, "U32": 4, "F32": 4, "I64": 8, "U64": 8, "F64": 8}


@dataclass(frozen=True)
class TensorEntry:
    """One tensor as a safetensors header declares it (offsets relative to the data start)."""
    dtype: str  # safetensors code: "F16", "F32", ...
    shape: tuple[int, ...]
    start: int
    end: int


@dataclass(frozen=True)
class Header:
    """A safetensors file's header, checked against the file's size; no tensor data read."""
    path: str
    label: str  # "map file PATH", "weights file PATH": how errors name the file
    file_bytes: int
    data_start: int  # 8 + the JSON header's length
    tensors: Mapping[str, TensorEntry]
    metadata: Mapping[str, str]


def _brief(value) -> str:
    """`value` as error messages show it (its repr, at most ~60 characters)."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _entry(name: str, v) -> TensorEntry:
    """`v` (one JSON header entry) as a TensorEntry; ValueError if it is malformed."""
    if not isinstance(v, dict) or not isinstance(v.get("dtype"), str):
        raise ValueError(f"tensor {_brief(name)}: no dtype")
    if v["dtype"] not in DTYPE_BYTES:
        raise ValueError(f"tensor {_brief(name)}: unknown dtype {_brief(v['dtype'])}")
    shape, offsets = v.get("shape"), v.get("data_offsets")
    if not isinstance(shape, list) or not all(type(d) is int and d >= 0 for d in shape):
        raise ValueError(f"tensor {_brief(name)}: bad shape {_brief(shape)}")
    if (not isinstance(offsets, list) or len(offsets) != 2
            or not all(type(o) is int for o in offsets) or not 0 <= offsets[0] <= offsets[1]):
        raise ValueError(f"tensor {_brief(name)}: bad data_offsets {_brief(offsets)}")
    nbytes = math.prod(shape) * DTYPE_BYTES[v["dtype"]]
    if offsets[1] - offsets[0] != nbytes:
        raise ValueError(f"tensor {_brief(name)}: data_offsets {offsets} span "
                         f"{offsets[1] - offsets[0]} bytes, but {v['dtype']} {_brief(shape)} "
                         f"needs {nbytes}")
    return TensorEntry(v["dtype"], tuple(shape), offsets[0], offsets[1])


def read_header(path, what: str, error: type[InputError]) -> Header:
    """The header of a safetensors file, or `error` naming the file. Reads the header only, and
    checks that its tensors tile the data exactly and that the data ends where the file ends."""
    label = f"{what} {path}"
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size < 8:
                raise error(f"{label}: not a safetensors file ({size} bytes, too short; "
                            f"truncated?)")
            (n,) = struct.unpack("<Q", f.read(8).ljust(8, b"\0"))
            if n > _MAX_HEADER or 8 + n > size:
                raise error(f"{label}: not a safetensors file (corrupt or truncated header)")
            text = f.read(n)
    except FileNotFoundError:
        raise error(f"{label}: no such file")
    except IsADirectoryError:
        raise error(f"{label}: is a directory, not a file")
    except OSError as e:
        raise error(f"{label}: cannot read ({e.strerror or e})")
    try:
        header = json.loads(text.decode("utf-8"))
        if not isinstance(header, dict):
            raise ValueError("header is not a JSON object")
        meta = header.get("__metadata__") or {}
        entries = {k: _entry(k, v) for k, v in header.items() if k != "__metadata__"}
    except (ValueError, RecursionError) as e:  # UnicodeDecodeError is a ValueError
        detail = str(e) if str(e).startswith("tensor ") else "corrupt header"
        raise error(f"{label}: not a safetensors file ({detail})")
    if not isinstance(meta, dict) or not all(isinstance(v, str) for v in meta.values()):
        raise error(f"{label}: corrupt safetensors metadata")
    end = 0
    for name, e in sorted(entries.items(), key=lambda kv: (kv[1].start, kv[1].end)):
        if e.start != end:
            raise error(f"{label}: not a safetensors file (tensor {_brief(name)} starts at data "
                        f"byte {e.start}, expected {end}: tensors overlap or leave a gap)")
        end = e.end
    need = 8 + n + end
    if size < need:
        raise error(f"{label}: truncated ({size} bytes; the data_offsets in its header need "
                    f"{need})")
    if size > need:
        raise error(f"{label}: {size - need} bytes beyond the data_offsets in its header "
                    f"({size} bytes; the header accounts for {need})")
    return Header(str(path), label, size, 8 + n, MappingProxyType(entries), MappingProxyType(meta))


def read_data(header: Header, error: type[InputError]) -> Tensors:
    """The tensors of the file `header` was read from (which must not have changed since)."""
    try:
        data = Path(header.path).read_bytes()
    except OSError as e:
        raise error(f"{header.label}: cannot read ({e.strerror or e})")
    if len(data) != header.file_bytes:
        raise error(f"{header.label}: changed while being read ({header.file_bytes} -> "
                    f"{len(data)} bytes)")
    try:
        return _st_load(data)
    except Exception as e:  # safetensors raises its own error type
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise error(f"{header.label}: corrupt safetensors data ({msg})")


def _read(path, what: str, error: type[InputError]) -> tuple[Tensors, dict[str, str]]:
    """Tensors and raw string metadata of a safetensors file, or `error` naming the file."""
    header = read_header(path, what, error)
    return read_data(header, error), dict(header.metadata)


def load_tensors(path, what: str = "weights file") -> tuple[Tensors, dict[str, str]]:
    """(tensors, string metadata) of a safetensors file; InputError naming it if it is bad."""
    return _read(path, what, InputError)


def save_map(path, tensors: dict[str, torch.Tensor], metadata: dict) -> None:
    """Write a map: `tensors` plus `metadata` (JSON-serialisable, must hold "encoder_sha256"),
    stored as JSON under the safetensors metadata key "acesel" with "format_version" added."""
    if not isinstance(metadata, dict) or not isinstance(metadata.get("encoder_sha256"), str):
        raise ValueError("map metadata must be a dict with an 'encoder_sha256' string")
    meta = dict(metadata)
    meta["format_version"] = FORMAT_VERSION
    text = json.dumps(meta, sort_keys=True, allow_nan=False)  # TypeError/ValueError if not JSON
    save_tensors(path, tensors, {METADATA_KEY: text})


def _short(h: str) -> str:
    return f"{h[:8]}…" if len(h) > 8 else h


def map_metadata(header: Header, encoder_sha256: Optional[str] = None) -> dict:
    """The acesel metadata (JSON object) of a map whose header is `header`. Raises
    MapFormatError (one line naming the file) if it is missing or not a JSON object, is of
    another format version, or (when `encoder_sha256` is given) was made with another encoder."""
    label, raw = header.label, header.metadata
    if METADATA_KEY not in raw:
        raise MapFormatError(f"{label}: no '{METADATA_KEY}' metadata; not an acesel map")
    try:
        meta = json.loads(raw[METADATA_KEY])
    except (ValueError, RecursionError):
        raise MapFormatError(f"{label}: its '{METADATA_KEY}' metadata is not valid JSON")
    if not isinstance(meta, dict):
        raise MapFormatError(f"{label}: its '{METADATA_KEY}' metadata is not a JSON object")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise MapFormatError(f"{label}: format version {version!r}, but this acesel_ros reads "
                             f"version {FORMAT_VERSION}; remake the map with this version")
    made_with = meta.get("encoder_sha256")
    if not isinstance(made_with, str) or not made_with:
        raise MapFormatError(f"{label}: metadata has no encoder_sha256")
    if encoder_sha256 is not None and made_with != encoder_sha256:
        raise MapFormatError(f"{label}: made with encoder {_short(made_with)}, but the loaded "
                             f"encoder is {_short(encoder_sha256)}; pass the encoder that made it")
    return meta


def load_map(path, encoder_sha256: Optional[str] = None) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors, metadata) of a map container. Raises MapFormatError (one line naming the file)
    if it is missing, not safetensors, truncated, or its metadata is refused by `map_metadata`.
    The container only: what the tensors and fields must be is checked by
    `mapcheck.check_map`, which every loader of a map for localization goes through."""
    header = read_header(path, "map file", MapFormatError)
    meta = map_metadata(header, encoder_sha256)
    return read_data(header, MapFormatError), meta
