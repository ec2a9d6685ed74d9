"""Map and weights files: safetensors (tensors + a JSON header), never pickle (SPEC §4).

A map file is a safetensors file whose metadata holds one key, "acesel", a JSON object with at
least "format_version" (FORMAT_VERSION) and "encoder_sha256" (see `weights_sha256`) besides
whatever the trainer records (sampling and training settings, scene centre, cluster centres).
Files are written atomically: serialised in memory, written to a temp file in the target's
directory, fsync'd and moved into place with os.replace; a failed save leaves nothing behind.
Loading checks the header itself before handing the bytes to safetensors, so that a bad file
is refused with one line naming it (MapFormatError for maps, InputError for weights files).
"""
from __future__ import annotations

import hashlib
import json
import os
import secrets
import struct
from pathlib import Path
from typing import Optional

import torch
from safetensors.torch import load as _st_load
from safetensors.torch import save as _st_save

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


def _write_atomic(path: Path, data: bytes) -> None:
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a directory, not a file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # umask applies
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable; not every filesystem allows this
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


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
    _write_atomic(Path(path), _st_save(flat, metadata))


Tensors = dict[str, torch.Tensor]


def _read(path, what: str, error: type[InputError]) -> tuple[Tensors, dict[str, str]]:
    """Tensors and raw string metadata of a safetensors file, or `error` naming the file."""
    label = f"{what} {path}"
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise error(f"{label}: no such file")
    except IsADirectoryError:
        raise error(f"{label}: is a directory, not a file")
    except OSError as e:
        raise error(f"{label}: cannot read ({e.strerror or e})")
    if len(data) < 8:
        raise error(f"{label}: not a safetensors file ({len(data)} bytes, too short; truncated?)")
    (n,) = struct.unpack("<Q", data[:8])
    if n > _MAX_HEADER or 8 + n > len(data):
        raise error(f"{label}: not a safetensors file (corrupt or truncated header)")
    try:
        header = json.loads(data[8:8 + n].decode("utf-8"))
        if not isinstance(header, dict):
            raise ValueError("header is not a JSON object")
        ends = [int(v["data_offsets"][1]) for k, v in header.items() if k != "__metadata__"]
    except (ValueError, UnicodeDecodeError, KeyError, TypeError, IndexError):
        raise error(f"{label}: not a safetensors file (corrupt header)")
    need = 8 + n + max(ends, default=0)
    if len(data) < need:
        raise error(f"{label}: truncated ({len(data)} bytes, needs {need})")
    try:
        tensors = _st_load(data)
    except Exception as e:  # safetensors raises its own error type
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise error(f"{label}: corrupt safetensors data ({msg})")
    meta = header.get("__metadata__") or {}
    if not isinstance(meta, dict):
        raise error(f"{label}: corrupt safetensors metadata")
    return tensors, meta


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


def load_map(path, encoder_sha256: Optional[str] = None) -> tuple[dict[str, torch.Tensor], dict]:
    """(tensors, metadata) of a map file. Raises MapFormatError (one line naming the file) if it
    is missing, not safetensors, truncated, has no or bad acesel metadata, is of another format
    version, or (when `encoder_sha256` is given) was made with another encoder."""
    tensors, raw = _read(path, "map file", MapFormatError)
    label = f"map file {path}"
    if METADATA_KEY not in raw:
        raise MapFormatError(f"{label}: no '{METADATA_KEY}' metadata; not an acesel map")
    try:
        meta = json.loads(raw[METADATA_KEY])
    except ValueError:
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
    return tensors, meta
