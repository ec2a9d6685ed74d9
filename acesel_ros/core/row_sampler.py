"""Which buffer rows each head-training batch reads.

Uniform (ACE's way, `focus` 0): shuffled passes over the buffer, every row once per pass.
Focused (`focus` > 0): the first pass is the same, so every row gets a loss; afterwards rows
are drawn with replacement, with probability proportional to (last loss of the row)^focus, in
chunks of CHUNK batches. A row's loss is updated whenever it is trained on. The idea is hard
example mining: rows the head already fits cost training time without teaching it much.
"""
from __future__ import annotations

import torch

CHUNK = 16  # batches drawn at once in the focused mode (one multinomial draw per chunk)
FLOOR = 1e-3  # a row's weight never drops below this share of the mean weight


class RowSampler:
    def __init__(self, n: int, batch: int, focus: float, device):
        self.n, self.batch, self.focus, self.device = n, batch, focus, device
        self.order = torch.randperm(n, device=device)
        self.pos = 0
        self.loss = torch.zeros(n, device=device) if focus > 0 else None

    def next(self) -> torch.Tensor:
        """Indices of the next batch."""
        if self.pos + self.batch > len(self.order):
            if self.loss is not None:  # after the first pass: draw by loss
                w = self.loss.clamp(min=0.0) ** self.focus
                w = w + FLOOR * w.mean().clamp(min=1e-12)
                self.order = torch.multinomial(w, CHUNK * self.batch, replacement=True)
            else:
                self.order = torch.randperm(self.n, device=self.device)
            self.pos = 0
        b = self.order[self.pos:self.pos + self.batch]
        self.pos += self.batch
        return b

    def update(self, rows: torch.Tensor, loss: torch.Tensor) -> None:
        """Record the per-row loss of a trained batch (a no-op when uniform)."""
        if self.loss is not None:
            self.loss[rows] = loss.detach().float()
