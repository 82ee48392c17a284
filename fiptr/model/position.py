"""Fixed sine positional encoding of a BEV map (Deformable DETR's PositionEmbeddingSine, normalised, scale 2π).

The decoder adds it to F0 where it reads F0 (cross-attention values, the present frame's mask head): on the
oracle-bev track F0 is a convolution of binary occupancy, so without it two identical cars far apart have identical
features and one query's mask lights up both.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def sine_positional_encoding(height: int, width: int, channels: int, *, temperature: float = 10000.0) -> Tensor:
    """[channels, height, width] encoding of cell (row i, column j); the first half of the channels encodes y (rows),
    the second x (columns), each as interleaved sin/cos of the cell centre normalised to (0, 2π) at geometric
    frequencies. `channels` must be divisible by 4."""
    if channels % 4:
        raise ValueError(f"the sine positional encoding needs channels divisible by 4, got {channels}")
    half = channels // 2
    scale = 2 * math.pi
    y = (torch.arange(height, dtype=torch.float64) + 0.5) / height * scale  # (H,)
    x = (torch.arange(width, dtype=torch.float64) + 0.5) / width * scale  # (W,)
    dim_t = temperature ** (2 * (torch.arange(half, dtype=torch.float64) // 2) / half)  # (C/2,)

    def encode(v: Tensor) -> Tensor:  # (N,) -> (C/2, N): sin on even channels, cos on odd ones
        phase = v[None, :] / dim_t[:, None]
        return torch.where((torch.arange(half) % 2 == 0)[:, None], phase.sin(), phase.cos())

    pos_y = encode(y)[:, :, None].expand(half, height, width)
    pos_x = encode(x)[:, None, :].expand(half, height, width)
    return torch.cat([pos_y, pos_x], dim=0).float()  # (C, H, W)
