"""State and action normalization learned from the demonstrations.

Every network of RMBIL works on z-scored states and actions. The statistics are estimated once from the demonstrations,
stored as buffers (so they are saved and loaded with the model), and never trained.
"""

from __future__ import annotations

import torch
from torch import nn


class Normalizer(nn.Module):
    """Affine z-scoring ``(v - mean) / std`` with statistics kept as buffers.

    Args:
        dim: Size of the normalized vector.
        min_std: Floor on the standard deviation, so that a constant dimension does not blow up.
    """

    def __init__(self, dim: int, min_std: float = 1e-3) -> None:
        super().__init__()
        self.min_std = float(min_std)
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, data: torch.Tensor) -> Normalizer:
        """Estimates the statistics from ``data`` of shape ``(N, dim)``; returns self."""
        data = data.reshape(-1, self.mean.shape[0]).to(self.mean)
        self.mean.copy_(data.mean(dim=0))
        self.std.copy_(data.std(dim=0, unbiased=False).clamp_min(self.min_std))
        return self

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        """Normalizes ``v``."""
        return (v - self.mean) / self.std

    def inverse(self, v: torch.Tensor) -> torch.Tensor:
        """Maps normalized values back to the original units."""
        return v * self.std + self.mean
