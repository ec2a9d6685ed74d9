"""Scene-agnostic feature encoders: 1 grey channel in, 512 channels at stride 8 out.

Two architectures share that interface:
- `FastEncoder`, the project's own, built for the CPU (strided convolutions down to 1/8,
  then depthwise-separable residual blocks, two of them dilated, for a ~110 px receptive
  field at a fraction of ACE's cost). Its weights ship inside the package as safetensors.
- `AceEncoder`, ACE's published layout (docs/reference.md, "ACE compatibility"), so users
  who hold ACE's pretrained file can point the tools at it
  (`load_encoder("…/ace_encoder_pretrained.pt")`).

Encoder identity is the sha256 of its weights (`mapfile.weights_sha256`); every map
records it, and a map is refused by another encoder.
"""
from __future__ import annotations

import math
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from .errors import InputError

STRIDE = 8
CHANNELS = 512
GREY_MEAN, GREY_STD = 0.4, 0.25  # ACE's input normalisation
DEFAULT_WEIGHTS = Path(__file__).resolve().parent.parent / "weights" / "encoder_v1.safetensors"


def normalise_grey(img_u8: torch.Tensor) -> torch.Tensor:
    """uint8 (or 0..255 float) grey N x 1 x H x W -> ACE-normalised float."""
    return (img_u8.float() / 255.0 - GREY_MEAN) / GREY_STD


class _SepBlock(nn.Module):
    """Residual depthwise-separable block: dw3x3 (dilated) -> BN -> ReLU -> pw1x1 -> BN, + x."""

    def __init__(self, c: int, dilation: int):
        super().__init__()
        self.dw = nn.Conv2d(c, c, 3, padding=dilation, dilation=dilation, groups=c, bias=False)
        self.bn1 = nn.BatchNorm2d(c)
        self.pw = nn.Conv2d(c, c, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c)

    def forward(self, x):
        return F.relu(x + self.bn2(self.pw(F.relu(self.bn1(self.dw(x))))))


class FastEncoder(nn.Module):
    """The project's CPU encoder (about 6 GFLOP at 640x480, against ACE's ~59)."""

    arch = "fast_v0"

    def __init__(self, width: int = 256, dilations=(1, 2, 1, 2)):
        super().__init__()

        def cbr(i, o, s):
            return nn.Sequential(nn.Conv2d(i, o, 3, stride=s, padding=1, bias=False),
                                 nn.BatchNorm2d(o), nn.ReLU(inplace=True))

        self.stem = nn.Sequential(cbr(1, 32, 2), cbr(32, 64, 2), cbr(64, 128, 2),
                                  nn.Conv2d(128, width, 1, bias=False), nn.BatchNorm2d(width),
                                  nn.ReLU(inplace=True))
        self.blocks = nn.Sequential(*[_SepBlock(width, d) for d in dilations])
        self.out = nn.Conv2d(width, CHANNELS, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """ACE-normalised grey N x 1 x H x W -> N x 512 x H/8 x W/8, each vector of norm sqrt(512)."""
        f = self.out(self.blocks(self.stem(x)))
        return F.normalize(f, dim=1) * math.sqrt(CHANNELS)


class AceEncoder(nn.Module):
    """ACE's encoder layout (docs/reference.md, "ACE compatibility"), for loading ACE's own
    pretrained file."""

    arch = "ace"

    def __init__(self):
        super().__init__()
        c = nn.Conv2d
        self.conv1, self.conv2 = c(1, 32, 3, 1, 1), c(32, 64, 3, 2, 1)
        self.conv3, self.conv4 = c(64, 128, 3, 2, 1), c(128, 256, 3, 2, 1)
        self.res1_conv1, self.res1_conv2, self.res1_conv3 = c(256, 256, 3, 1, 1), c(256, 256, 1), c(256, 256, 3, 1, 1)
        self.res2_conv1, self.res2_conv2, self.res2_conv3 = c(256, 512, 3, 1, 1), c(512, 512, 1), c(512, 512, 3, 1, 1)
        self.res2_skip = c(256, 512, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.conv1(x))
        x = F.relu(self.conv2(x))
        x = F.relu(self.conv3(x))
        res = F.relu(self.conv4(x))
        x = F.relu(self.res1_conv1(res))
        x = F.relu(self.res1_conv2(x))
        x = F.relu(self.res1_conv3(x))
        res = res + x
        x = F.relu(self.res2_conv1(res))
        x = F.relu(self.res2_conv2(x))
        x = F.relu(self.res2_conv3(x))
        return self.res2_skip(res) + x


ARCHS = {FastEncoder.arch: FastEncoder, AceEncoder.arch: AceEncoder}


def save_encoder(model: nn.Module, path, extra: dict | None = None) -> None:
    """Write encoder weights as safetensors (atomic), with its architecture in the metadata."""
    from .mapfile import save_tensors

    meta = {k: str(v) for k, v in {"arch": model.arch, **(extra or {})}.items()}
    save_tensors(path, {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, meta)


def load_encoder(path=None, device: str | torch.device = "cpu") -> tuple[nn.Module, str]:
    """Load an encoder and return (model in eval mode, sha256 identity).

    `path` None -> the shipped default. A `.safetensors` file carries its architecture in
    the metadata; a `.pt`/`.pth` file is taken as ACE's state_dict, loaded with
    weights_only=True (never a full unpickle).
    """
    from .mapfile import load_tensors, weights_sha256

    path = Path(path) if path else DEFAULT_WEIGHTS
    if not path.is_file():
        raise InputError(f"{path}: encoder weights file not found")
    if path.suffix in (".pt", ".pth"):
        try:
            state = torch.load(str(path), map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unpickling failure is bad input
            raise InputError(f"{path}: not a loadable PyTorch state_dict ({type(e).__name__})") from None
        if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
            raise InputError(f"{path}: expected a state_dict of tensors (ACE encoder layout)")
        model, meta = AceEncoder(), {"arch": "ace"}
    else:
        state, meta = load_tensors(path)
        arch = meta.get("arch")
        if arch not in ARCHS:
            raise InputError(f"{path}: unknown encoder architecture {arch!r} in metadata")
        model = ARCHS[arch]()
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        first = str(e).strip().splitlines()[0]
        raise InputError(f"{path}: weights do not match the {meta.get('arch')} layout: {first}") from None
    model.eval().requires_grad_(False)
    return model.to(device), weights_sha256(state)


def feature_centres(h_feat: int, w_feat: int) -> torch.Tensor:
    """Pixel coordinates (x, y) of each stride-8 feature cell centre, h x w x 2.

    Cell (i, j) covers pixels 8j..8j+7, so its centre is at 8j + 3.5 (pixel centres at
    integer coordinates).
    """
    ys = torch.arange(h_feat, dtype=torch.float32) * STRIDE + (STRIDE - 1) / 2
    xs = torch.arange(w_feat, dtype=torch.float32) * STRIDE + (STRIDE - 1) / 2
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy], -1)


def resolve_device(device: str = "auto") -> torch.device:
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device not in ("cpu", "cuda") and not device.startswith("cuda:"):
        raise InputError(f"device: expected auto, cpu or cuda, got {device!r}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise InputError("device: cuda requested but no CUDA device is available")
    return torch.device(device)
