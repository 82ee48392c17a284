"""Lift-splat-shoot view transformer: image features + a depth distribution -> per-frame BEV, and its depth loss.

Lift: a 1x1 conv predicts D depth logits and C features per feature pixel (stride 16 or 8); softmax over depth and the
outer product give C features at each of the D frustum points. Splat: each frustum point goes to ego coordinates
(K^-1, cam2ego), falls into one BEV cell (single z bin), and one index_add over all points of all cameras and
frames sum-pools them. Depth bins are D equal intervals of [depth_min_m, depth_max_m); a frustum point sits at its
bin's centre, and the depth loss (BEVDepth) classifies the bin of the rendered depth.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from simdata.geometry import BEVGrid

IGNORE = -1  # depth target of sky, out-of-range and padding pixels
Z_RANGE_M = (-3.0, 5.0)  # frustum points kept: ground (z = 0) to above a bus, with slack for ray error


def depth_bin_centres(depth_min_m: float, depth_max_m: float, bins: int) -> torch.Tensor:
    """[D] centres of D equal depth bins over [depth_min_m, depth_max_m), metres."""
    width = (depth_max_m - depth_min_m) / bins
    return depth_min_m + (torch.arange(bins, dtype=torch.float32) + 0.5) * width


def feature_pixel_centres(image_hw: tuple[int, int], feat_hw: tuple[int, int]) -> torch.Tensor:
    """[fh, fw, 2] image (u, v) of each feature pixel's centre (pixel k spans [k, k + 1), as simdata.cameras).

    Feature pixel (i, j) covers image pixels [s i, s (i + 1)) with s = image size / feature size (the stride when the
    image side is a multiple of it), so its centre is at (j + 0.5) s_w, (i + 0.5) s_h.
    """
    (h, w), (fh, fw) = image_hw, feat_hw
    v = (torch.arange(fh, dtype=torch.float32) + 0.5) * (h / fh)
    u = (torch.arange(fw, dtype=torch.float32) + 0.5) * (w / fw)
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([uu, vv], dim=-1)


def frustum_to_ego(
    pixels_uv: torch.Tensor, depths_m: torch.Tensor, intrinsics: torch.Tensor, cam2ego: torch.Tensor
) -> torch.Tensor:
    """Ego (x, y, z) of every frustum point: p_ego = R (d K^-1 [u, v, 1]) + t.

    Args:
        pixels_uv: [fh, fw, 2] image pixel coordinates.
        depths_m: [D] camera depths (camera z, metres).
        intrinsics: [..., 3, 3] K.
        cam2ego: [..., 4, 4] camera (x right, y down, z forward) to ego.

    Returns [..., D, fh, fw, 3] in metres.
    """
    ones = torch.ones_like(pixels_uv[..., :1])
    homog = torch.cat([pixels_uv, ones], dim=-1).to(intrinsics.dtype)  # (fh, fw, 3)
    rays = cam2ego[..., :3, :3] @ torch.linalg.inv(intrinsics)  # (..., 3, 3): pixel -> ego direction at depth 1
    dirs = torch.einsum("...ij,hwj->...hwi", rays, homog)  # (..., fh, fw, 3)
    points = dirs[..., None, :, :, :] * depths_m.to(dirs.dtype)[:, None, None, None]  # (..., D, fh, fw, 3)
    return points + cam2ego[..., None, None, None, :3, 3]


def bev_cell_index(points: torch.Tensor, grid: BEVGrid, z_range_m: tuple[float, float] = Z_RANGE_M) -> torch.Tensor:
    """Flat BEV cell (row W + col) of [..., 3] ego points; H W marks points outside the grid or the z range.

    Cell (row, col) spans x in [x_min + col res, x_min + (col + 1) res) and the same for y and rows (BEVGrid).
    """
    x, y, z = points.unbind(-1)
    col = torch.floor((x - grid.x_min_m) / grid.resolution_m).long()
    row = torch.floor((y - grid.y_min_m) / grid.resolution_m).long()
    inside = (col >= 0) & (col < grid.W) & (row >= 0) & (row < grid.H) & (z >= z_range_m[0]) & (z <= z_range_m[1])
    return torch.where(inside, row * grid.W + col, torch.full_like(col, grid.H * grid.W))


def splat(values: torch.Tensor, cells: torch.Tensor, grid: BEVGrid) -> torch.Tensor:
    """Sum-pool point features into their BEV cells with one index_add over every point of every map.

    Args:
        values: [M, P, C] features of P points for each of M output maps.
        cells: [M, P] flat cell per point from bev_cell_index (H W = dropped).

    Returns [M, C, H, W]. Dropped points go to one spare row per map that is cut off afterwards, so the shapes
    never depend on the data (no boolean indexing, no host sync on a GPU).
    """
    M, P, C = values.shape
    HW1 = grid.H * grid.W + 1
    flat = (cells + torch.arange(M, device=cells.device)[:, None] * HW1).reshape(-1)  # (M P,)
    out = values.new_zeros(M * HW1, C).index_add_(0, flat, values.reshape(M * P, C))
    out = out.view(M, HW1, C)[:, :-1]  # (M, H W, C)
    return out.transpose(1, 2).reshape(M, C, grid.H, grid.W)


class LSSViewTransformer(nn.Module):
    """Image features of every camera of M frames -> M BEV maps in each frame's own ego frame.

    Args:
        in_channels: image feature channels (the neck's).
        bev_channels: C, BEV feature channels.
        depth_min_m, depth_max_m, depth_bins: the D depth bins.
        grid: the BEV grid.
        image_hw: input image (h, w), pixels.
        feat_hw: feature map (fh, fw) (the feature stride).
        z_range_m: frustum points kept, ego z.

    forward(feats [M N, in_channels, fh, fw], intrinsics [M, N, 3, 3], cam2ego [M, N, 4, 4])
        -> (bev [M, C, H, W], depth_logits [M, N, D, fh, fw]).
    """

    pixels_uv: torch.Tensor  # (fh, fw, 2) image (u, v) of the feature pixel centres
    depths_m: torch.Tensor  # (D,) depth bin centres

    def __init__(
        self,
        *,
        in_channels: int,
        bev_channels: int,
        depth_min_m: float,
        depth_max_m: float,
        depth_bins: int,
        grid: BEVGrid,
        image_hw: tuple[int, int],
        feat_hw: tuple[int, int],
        z_range_m: tuple[float, float] = Z_RANGE_M,
    ) -> None:
        super().__init__()
        self.grid, self.bev_channels, self.depth_bins, self.z_range_m = grid, bev_channels, depth_bins, z_range_m
        self.depth_range_m = (depth_min_m, depth_max_m)
        self.depth_net = nn.Conv2d(in_channels, depth_bins + bev_channels, 1)
        # Fixed by the config, so not in the state dict.
        self.register_buffer("pixels_uv", feature_pixel_centres(image_hw, feat_hw), persistent=False)
        self.register_buffer("depths_m", depth_bin_centres(depth_min_m, depth_max_m, depth_bins), persistent=False)

    def cell_indices(self, intrinsics: torch.Tensor, cam2ego: torch.Tensor) -> torch.Tensor:
        """[M, N D fh fw] flat BEV cell of every frustum point (order: camera, depth, row, column)."""
        # Geometry in fp32 whatever the autocast: bf16 has a 0.25 m step at 50 m, a quarter of a cell.
        with torch.no_grad(), torch.autocast(intrinsics.device.type, enabled=False):
            pts = frustum_to_ego(self.pixels_uv, self.depths_m, intrinsics.float(), cam2ego.float())
            cells = bev_cell_index(pts, self.grid, self.z_range_m)  # (M, N, D, fh, fw)
        return cells.flatten(1)

    def forward(
        self, feats: torch.Tensor, intrinsics: torch.Tensor, cam2ego: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        M, N = intrinsics.shape[:2]
        D, C = self.depth_bins, self.bev_channels
        out = self.depth_net(feats)  # (M N, D + C, fh, fw)
        fh, fw = out.shape[-2:]
        out = out.view(M, N, D + C, fh, fw)
        depth_logits, context = out[:, :, :D], out[:, :, D:]
        with torch.autocast(feats.device.type, enabled=False):
            # Sum pooling adds hundreds of points per cell: accumulate in fp32.
            prob = depth_logits.float().softmax(dim=2)  # (M, N, D, fh, fw)
            context = context.float().permute(0, 1, 3, 4, 2)  # (M, N, fh, fw, C)
            lifted = prob[..., None] * context[:, :, None]  # (M, N, D, fh, fw, C)
            bev = splat(lifted.reshape(M, N * D * fh * fw, C), self.cell_indices(intrinsics, cam2ego), self.grid)
        return bev, depth_logits  # (M, C, H, W), (M, N, D, fh, fw)


def depth_targets(
    depth_m: torch.Tensor, feat_hw: tuple[int, int], *, depth_min_m: float, depth_max_m: float, bins: int
) -> torch.Tensor:
    """Depth bin per feature pixel from a rendered depth image (BEVDepth): the nearest surface in its patch.

    Args:
        depth_m: [..., h, w] metres, 0 where sky.
        feat_hw: (fh, fw); a patch is ceil(h / fh) x ceil(w / fw) pixels, padded with sky at the bottom/right.

    Returns [..., fh, fw] int64 bin indices, IGNORE (-1) where the whole patch is sky or the depth is outside
    [depth_min_m, depth_max_m).
    """
    h, w = depth_m.shape[-2:]
    fh, fw = feat_hw
    ph, pw = -(-h // fh), -(-w // fw)
    d = F.pad(depth_m.float(), (0, fw * pw - w, 0, fh * ph - h))  # sky padding
    d = torch.where(d > 0, d, torch.full_like(d, float("inf")))
    d = d.reshape(*d.shape[:-2], fh, ph, fw, pw).amin(dim=(-3, -1))  # (..., fh, fw)
    width = (depth_max_m - depth_min_m) / bins
    valid = (d >= depth_min_m) & (d < depth_max_m)  # inf (all sky) fails here
    bin_index = torch.floor((d.clamp(depth_min_m, depth_max_m) - depth_min_m) / width).long().clamp_max(bins - 1)
    return torch.where(valid, bin_index, torch.full_like(bin_index, IGNORE))


def depth_loss(
    depth_logits: torch.Tensor,
    depth_m: torch.Tensor,
    *,
    depth_min_m: float,
    depth_max_m: float,
    count_mean: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> torch.Tensor:
    """Mean cross-entropy of the depth distribution against the rendered depth's bin, over valid feature pixels.

    Args:
        depth_logits: [..., D, fh, fw] (the encoder's "depth_logits", e.g. [B, T_in, N, D, fh, fw]).
        depth_m: [..., h, w] rendered depth with the same leading dims (the batch's "depth"), 0 = sky.
        count_mean: maps the local number of valid pixels to its mean over ranks (None: one process).

    Returns a scalar; 0 (still attached to the graph) when no pixel is valid.
    """
    D, fh, fw = depth_logits.shape[-3:]
    target = depth_targets(depth_m, (fh, fw), depth_min_m=depth_min_m, depth_max_m=depth_max_m, bins=D)
    logits = depth_logits.reshape(-1, D, fh, fw).float()
    target = target.reshape(-1, fh, fw)
    total = F.cross_entropy(logits, target, ignore_index=IGNORE, reduction="sum")
    count = (target != IGNORE).sum().float()
    return total / (count_mean(count) if count_mean else count).clamp_min(1)
