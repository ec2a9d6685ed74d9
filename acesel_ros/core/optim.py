"""The head's optimisers: AdamW, or Muon on the hidden weight matrices with AdamW for the rest.

Muon (Jordan et al., 2024) replaces each weight matrix's momentum by its nearest semi-orthogonal
matrix (five Newton-Schulz iterations of the quintic with coefficients 3.4445, -4.7750, 2.0315),
so every direction of the update moves at the same rate. Its update is scaled by
0.2 sqrt(max(rows, cols)) to the RMS of an Adam update (Liu et al., 2025, "Muon is scalable"),
so one learning-rate schedule serves both kinds of parameter.
"""
from __future__ import annotations

import torch
from torch import nn

OPTIMIZERS = ("adamw", "muon")
NS_COEFFS = (3.4445, -4.7750, 2.0315)


def orthogonalize(g: torch.Tensor, steps: int = 5) -> torch.Tensor:
    """The semi-orthogonal factor U V^T of g = U S V^T, approximately (Newton-Schulz)."""
    a, b, c = NS_COEFFS
    x = g / (g.norm() + 1e-7)
    tall = x.shape[0] > x.shape[1]
    if tall:
        x = x.T
    for _ in range(steps):
        s = x @ x.T
        x = a * x + (b * s + c * s @ s) @ x
    return x.T if tall else x


class MuonAdamW(torch.optim.Optimizer):
    """Muon for the parameters of groups with `muon=True`, AdamW for the others."""

    def __init__(self, groups, lr: float, momentum: float = 0.95, betas=(0.9, 0.999), eps: float = 1e-8,
                 weight_decay: float = 0.01, ns_steps: int = 5):
        super().__init__(groups, dict(lr=lr, momentum=momentum, betas=betas, eps=eps,
                                      weight_decay=weight_decay, ns_steps=ns_steps, muon=False))

    @torch.no_grad()
    def step(self, closure=None):
        for group in self.param_groups:
            lr, wd = group["lr"], group["weight_decay"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                st = self.state[p]
                p.mul_(1.0 - lr * wd)
                if group["muon"]:
                    buf = st.setdefault("momentum", torch.zeros_like(p))
                    buf.lerp_(p.grad, 1.0 - group["momentum"])
                    g = p.grad.lerp(buf, group["momentum"])  # Nesterov
                    upd = orthogonalize(g, group["ns_steps"])
                    p.add_(upd, alpha=-lr * 0.2 * max(p.shape) ** 0.5)
                else:
                    b1, b2 = group["betas"]
                    st["step"] = st.get("step", 0) + 1
                    m = st.setdefault("m", torch.zeros_like(p))
                    v = st.setdefault("v", torch.zeros_like(p))
                    m.lerp_(p.grad, 1.0 - b1)
                    v.mul_(b2).addcmul_(p.grad, p.grad, value=1.0 - b2)
                    denom = (v / (1.0 - b2 ** st["step"])).sqrt_().add_(group["eps"])
                    p.addcdiv_(m, denom, value=-lr / (1.0 - b1 ** st["step"]))


def head_optimizer(head: nn.Module, name: str, lr: float) -> torch.optim.Optimizer:
    """The optimiser `name` (one of OPTIMIZERS) over the head's parameters. Muon takes every
    weight matrix whose both sides are at least 16 (the hidden layers and the input layer);
    the biases and the 4-row output layer stay with AdamW."""
    if name == "adamw":
        return torch.optim.AdamW(head.parameters(), lr=lr)
    if name != "muon":
        raise ValueError(f"unknown optimizer {name!r} (choose from {', '.join(OPTIMIZERS)})")
    ortho = [p for p in head.parameters() if p.dim() == 2 and min(p.shape) >= 16]
    ids = {id(p) for p in ortho}
    rest = [p for p in head.parameters() if id(p) not in ids]
    return MuonAdamW([{"params": ortho, "muon": True}, {"params": rest}], lr=lr)
