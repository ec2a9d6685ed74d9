"""Which tensors a map holds, derived from the modules that use them.

A map stores, per regression head j, its state_dict under `head{j}.<name>` (parameters in fp16,
buffers such as the scene centre in fp32) and, when the sampling strategy trained one, the
spatial attention network's state_dict under `attention.<name>` (fp32). Names and shapes are
never listed here: they come from instantiating the modules on the "meta" device (no memory,
no initialisation work), so a change to `RegressionHead` or `SpatialAttention` changes what
is written and what is expected in the same step. The trainer writes through `head_tensors` /
`attention_tensors`, the loaders build through `build_head` / `build_attention`, and
`mapcheck` compares a file's header with `head_specs` / `attention_specs`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import torch
from torch import nn

from .attention import SpatialAttention
from .head import RegressionHead

HEAD_PREFIX = "head"
ATTENTION_PREFIX = "attention."
CENTRE = "centre"  # RegressionHead's scene-centre buffer

# safetensors dtype codes (a map stores F16 and F32; the others name what a bad map holds)
_CODES = {torch.float16: "F16", torch.float32: "F32", torch.bfloat16: "BF16",
          torch.float64: "F64", torch.int64: "I64", torch.int32: "I32", torch.int16: "I16",
          torch.int8: "I8", torch.uint8: "U8", torch.bool: "BOOL"}


def dtype_code(dtype: torch.dtype) -> str:
    """The safetensors code of `dtype` ("F16", "F32", ...)."""
    return _CODES.get(dtype, str(dtype).replace("torch.", ""))


@dataclass(frozen=True)
class TensorSpec:
    """A tensor a map must hold: its full name, shape and stored dtype (safetensors code)."""
    name: str
    shape: tuple[int, ...]
    dtype: str


@dataclass(frozen=True)
class HeadShape:
    """What the map's metadata says about the architecture of each of its heads."""
    width: int
    blocks: int

    def kwargs(self) -> dict:
        """RegressionHead keyword arguments for a head of this shape."""
        return {"width": self.width, "blocks": self.blocks}


def head_prefix(j: int) -> str:
    return f"{HEAD_PREFIX}{j}."


def _head_dtype(module: nn.Module, name: str) -> torch.dtype:
    buffers = {n for n, _ in module.named_buffers()}
    return torch.float32 if name in buffers else torch.float16


def _specs(module: nn.Module, prefix: str, dtype_of) -> list[TensorSpec]:
    return [TensorSpec(prefix + name, tuple(v.shape), dtype_code(dtype_of(module, name)))
            for name, v in module.state_dict().items()]


def head_specs(shape: HeadShape, count: int) -> list[TensorSpec]:
    """The tensors of heads 0 .. count-1 of a map whose heads have `shape`. The caller bounds
    the shape first: this instantiates one head on the meta device (time grows with blocks)."""
    with torch.device("meta"):
        head = RegressionHead(**shape.kwargs())
    return [spec for j in range(count) for spec in _specs(head, head_prefix(j), _head_dtype)]


def attention_specs() -> list[TensorSpec]:
    """The tensors a map with an attention network must hold."""
    with torch.device("meta"):
        att = SpatialAttention()
    return _specs(att, ATTENTION_PREFIX, lambda m, n: torch.float32)


def head_tensors(head: RegressionHead, j: int) -> dict[str, torch.Tensor]:
    """Head j's tensors as a map stores them (CPU, contiguous, stored dtypes)."""
    return {head_prefix(j) + name: v.to("cpu", _head_dtype(head, name)).contiguous()
            for name, v in head.state_dict().items()}


def attention_tensors(att: SpatialAttention) -> dict[str, torch.Tensor]:
    """The attention network's tensors as a map stores them."""
    return {ATTENTION_PREFIX + name: v.to("cpu", torch.float32).contiguous()
            for name, v in att.state_dict().items()}


def _state(tensors: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k[len(prefix):]: v.float() for k, v in tensors.items() if k.startswith(prefix)}


def build_head(tensors: dict[str, torch.Tensor], shape: HeadShape, j: int) -> RegressionHead:
    """Head j (fp32, eval mode, no gradients) from a checked map's tensors."""
    head = RegressionHead(**shape.kwargs())
    head.load_state_dict(_state(tensors, head_prefix(j)), strict=True)
    return head.eval().requires_grad_(False)


def build_attention(tensors: dict[str, torch.Tensor]) -> Optional[SpatialAttention]:
    """The attention network (eval mode) from a checked map's tensors; None if it has none."""
    state = _state(tensors, ATTENTION_PREFIX)
    if not state:
        return None
    att = SpatialAttention()
    att.load_state_dict(state, strict=True)
    return att.eval().requires_grad_(False)
