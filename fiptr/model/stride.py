"""The coarser grid the predictor and the decoder run on (ModelConfig.bev_stride): F0 pooled down to it, and
outputs brought back up to the label grid. One place for every model family."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor


def to_predictor_grid(bev: Tensor, stride: int) -> Tensor:
    """[B, C, H, W] on the label grid -> [B, C, H / stride, W / stride], average-pooled."""
    return F.avg_pool2d(bev, stride) if stride > 1 else bev


def to_label_grid(x: Tensor, stride: int, scale: float = 1.0) -> Tensor:
    """[..., h, w] -> [..., h * stride, w * stride] bilinearly, each map on its own (so upsampling some queries'
    masks equals picking them from all upsampled ones), times `scale`: a vector field in coarse cells (flow,
    offsets) becomes one in label cells with scale = stride."""
    if stride > 1:
        *lead, h, w = x.shape
        up = F.interpolate(x.reshape(-1, 1, h, w), scale_factor=stride, mode="bilinear", align_corners=False)
        x = up.view(*lead, h * stride, w * stride)
    return x * scale if scale != 1 else x
