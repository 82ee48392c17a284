"""Temporal fusion of the per-frame BEV maps (BEVDet4D): warp the past into the present ego frame, concatenate,
convolve; then the small residual BEV encoder that gives F0 (the released head's BevEncode role).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from fiptr.model.encoder.backbone import BasicBlock, conv_bn_relu
from simdata.geometry import BEVGrid


def present_cell_centres(grid: BEVGrid, device: torch.device | None = None) -> torch.Tensor:
    """[H, W, 4] homogeneous ego points (x, y, 0, 1) of the cell centres (rows along y, columns along x)."""
    x = grid.x_min_m + (torch.arange(grid.W, dtype=torch.float32, device=device) + 0.5) * grid.resolution_m
    y = grid.y_min_m + (torch.arange(grid.H, dtype=torch.float32, device=device) + 0.5) * grid.resolution_m
    yy, xx = torch.meshgrid(y, x, indexing="ij")
    return torch.stack([xx, yy, torch.zeros_like(xx), torch.ones_like(xx)], dim=-1)


def invert_rigid(T: torch.Tensor) -> torch.Tensor:
    """Inverse of [..., 4, 4] rigid transforms: [R^T, -R^T t]."""
    R_inv = T[..., :3, :3].transpose(-1, -2)
    out = torch.zeros_like(T)
    out[..., :3, :3] = R_inv
    out[..., :3, 3] = -(R_inv @ T[..., :3, 3:]).squeeze(-1)
    out[..., 3, 3] = 1.0
    return out


def warp_to_present(bev: torch.Tensor, ego_motion: torch.Tensor, grid: BEVGrid) -> torch.Tensor:
    """Resample each frame's BEV (in its own ego frame) into the present ego frame.

    Args:
        bev: [B, T, C, H, W], frame t in frame t's ego frame.
        ego_motion: [B, T, 4, 4], frame t's ego pose in the present ego frame (maps frame-t points to present).
        grid: the BEV grid of both.

    Returns [B, T, C, H, W]: the present cell at ego point p takes frame t's feature at inv(E_t) p (bilinear,
    zeros outside frame t's grid). Frames whose pose is the identity come back unchanged.
    """
    B, T, C, H, W = bev.shape
    # fp32 whatever the autocast: bf16 coordinates would shift features by a fraction of a cell.
    with torch.autocast(bev.device.type, enabled=False):
        p = present_cell_centres(grid, bev.device)  # (H, W, 4)
        q = torch.einsum("btij,hwj->bthwi", invert_rigid(ego_motion.float()), p)  # (B, T, H, W, 4)
        # grid_sample, align_corners=False: -1 and +1 are the outer edges of the first and last cells.
        gx = (q[..., 0] - grid.x_min_m) / (grid.x_max_m - grid.x_min_m) * 2 - 1
        gy = (q[..., 1] - grid.y_min_m) / (grid.y_max_m - grid.y_min_m) * 2 - 1
        coords = torch.stack([gx, gy], dim=-1).reshape(B * T, H, W, 2)
        out = F.grid_sample(bev.reshape(B * T, C, H, W).float(), coords, mode="bilinear", padding_mode="zeros",
                            align_corners=False)  # fmt: skip
    return out.to(bev.dtype).view(B, T, C, H, W)


class TemporalFusion(nn.Module):
    """BEVDet4D fusion: the aligned T_in maps concatenated on channels, a conv-BN-ReLU, then residual blocks.

    forward: aligned [B, T_in, C_in, H, W] -> [B, out_channels, H, W].
    """

    def __init__(self, *, in_channels: int, frames: int, out_channels: int, blocks: int = 1) -> None:
        super().__init__()
        self.frames = frames
        layers: list[nn.Module] = [conv_bn_relu(frames * in_channels, out_channels)]
        layers += [BasicBlock(out_channels, out_channels) for _ in range(blocks)]
        self.net = nn.Sequential(*layers)

    def forward(self, aligned: torch.Tensor) -> torch.Tensor:
        if aligned.shape[1] != self.frames:
            raise ValueError(f"TemporalFusion was built for {self.frames} frames, got {aligned.shape[1]}")
        return self.net(aligned.flatten(1, 2))  # (B, T_in C_in, H, W) -> (B, out_channels, H, W)


class BEVResidualEncoder(nn.Module):
    """The head's BEV encoder, kept cheap: residual blocks at 1/2 and 1/4 for context, upsampled back with skips.

    forward: [B, C, H, W] -> F0 [B, C, H, W]. The down path grows the receptive field (about 50 cells) at a fraction of
    the cost of full-resolution blocks; the skips keep cell-accurate detail; the last 1x1 conv has no activation,
    so F0 is signed, as the released BevEncode's output.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        C = channels
        self.down1 = nn.Sequential(BasicBlock(C, C, stride=2), BasicBlock(C, C))  # (H/2)
        self.down2 = nn.Sequential(BasicBlock(C, 2 * C, stride=2), BasicBlock(2 * C, 2 * C))  # (H/4)
        self.up1 = conv_bn_relu(2 * C + C, C)
        self.up0 = conv_bn_relu(C, C)
        self.out = nn.Conv2d(C, C, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x1 = self.down1(x)  # (B, C, H/2, W/2)
        x2 = self.down2(x1)  # (B, 2C, H/4, W/4)
        # Resize to the skip's size (not x2): odd sides such as 25 do not halve exactly.
        y = self.up1(torch.cat([x1, F.interpolate(x2, size=x1.shape[-2:], mode="bilinear", align_corners=False)], 1))
        # Full resolution is the expensive level (H W = 10^4 cells at 1 m): add the skip rather than concatenate.
        y = self.up0(x + F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False))
        return self.out(y)  # (B, C, H, W)
