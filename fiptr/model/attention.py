"""Single-level multi-head deformable attention in plain PyTorch and its flow-aware variant (FADA), for the predictor.

Coordinates: reference points are normalised (x, y) in [0, 1], x along columns (W), y along rows (H), with the centre
of cell (row i, column j) at ((j + 0.5) / W, (i + 0.5) / H); sampling offsets are in cells. Sampling is bilinear with
zeros outside the map and align_corners=False, so a location maps to grid_sample's [-1, 1] frame as 2 * loc - 1.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class DeformableAttention(nn.Module):
    """Deformable attention over one BEV map (Deformable DETR with one level): each query reads `points` bilinear
    samples per head around its reference point and mixes them with softmax weights predicted from the query.

    Args:
        embed_dim: C, the width of queries and values; divisible by `heads`.
        heads: attention heads M.
        points: sampled keys K per head.
        offset_extra_dim: extra per-query channels that enter the sampling-offset projection only (FADA's flow).
            They are concatenated *before* the query, concat(offset_extra, query), so columns
            `sampling_offsets.weight[:, :offset_extra_dim]` are theirs (the paper's Δp' = W · concat(flow, Q)).
    """

    def __init__(self, *, embed_dim: int, heads: int, points: int, offset_extra_dim: int = 0) -> None:
        super().__init__()
        if embed_dim % heads:
            raise ValueError(f"embed_dim {embed_dim} must be divisible by heads {heads}")
        self.embed_dim = embed_dim
        self.heads = heads
        self.points = points
        self.offset_extra_dim = offset_extra_dim
        self.value_proj = nn.Linear(embed_dim, embed_dim)
        self.sampling_offsets = nn.Linear(embed_dim + offset_extra_dim, heads * points * 2)
        self.attention_weights = nn.Linear(embed_dim, heads * points)
        self.output_proj = nn.Linear(embed_dim, embed_dim)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """Deformable DETR's init: head m's points start on a ray at angle 2πm/M, at 1..K cells (on the unit square,
        as the original), with uniform attention; so the extra (flow) columns start at zero and are learned."""
        nn.init.zeros_(self.sampling_offsets.weight)
        thetas = torch.arange(self.heads, dtype=torch.float32) * (2.0 * math.pi / self.heads)
        direction = torch.stack([thetas.cos(), thetas.sin()], dim=-1)  # (heads, 2)
        direction = direction / direction.abs().amax(dim=-1, keepdim=True)
        scale = torch.arange(1, self.points + 1, dtype=torch.float32)  # (points,)
        bias = direction[:, None, :] * scale[None, :, None]  # (heads, points, 2)
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(bias.flatten())
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        for proj in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(proj.weight)
            nn.init.zeros_(proj.bias)

    def forward(
        self, query: Tensor, reference_points: Tensor, value: Tensor, offset_extra: Tensor | None = None
    ) -> Tensor:
        """Attend from `query` to `value` around `reference_points`.

        Args:
            query: (B, L, C), positional encoding already added by the caller.
            reference_points: (B, L, 2) normalised (x, y); a leading dimension of 1 broadcasts over the batch.
            value: (B, C, H, W) the map to sample.
            offset_extra: (B, L, offset_extra_dim) or None when offset_extra_dim == 0.

        Returns:
            (B, L, C), without the residual (the caller adds it).
        """
        return self._attend(query, reference_points, value, offset_extra)

    def _attend(self, query: Tensor, reference_points: Tensor, value: Tensor, offset_extra: Tensor | None) -> Tensor:
        B, L, C = query.shape
        H, W = value.shape[-2:]
        M, K = self.heads, self.points
        if (offset_extra is None) != (self.offset_extra_dim == 0):
            raise ValueError(f"offset_extra must be given exactly when offset_extra_dim > 0 ({self.offset_extra_dim})")

        # The value projection as a matmul on (B, C, HW): its output channels are already head-major, so the
        # per-head maps are a free view, with no transpose of the whole map.
        v = torch.matmul(self.value_proj.weight, value.flatten(2)) + self.value_proj.bias[:, None]  # (B, C, HW)
        v = v.reshape(B * M, C // M, H, W)  # (B*heads, C/heads, H, W)

        offset_in = query if offset_extra is None else torch.cat([offset_extra.to(query.dtype), query], dim=-1)
        offsets = self.sampling_offsets(offset_in).view(B, L, M, K, 2)  # (B, L, heads, points, 2) in cells
        # Cells -> normalised units, in at least fp32 (also under autocast) so the locations keep sub-cell precision.
        dtype = torch.promote_types(offsets.dtype, torch.float32)
        cell = torch.tensor([1.0 / W, 1.0 / H], dtype=dtype, device=query.device)
        loc = reference_points[:, :, None, None, :].to(dtype) + offsets.to(dtype) * cell  # (B, L, heads, points, 2)
        grid = (2.0 * loc - 1.0).permute(0, 2, 1, 3, 4).reshape(B * M, L, K, 2)  # (B*heads, L, points, 2)

        weights = self.attention_weights(query).view(B, L, M, K).softmax(dim=-1)  # (B, L, heads, points)
        weights = weights.permute(0, 2, 1, 3).reshape(B * M, 1, L, K)  # (B*heads, 1, L, points)

        # grid_sample wants input and grid of one dtype; that of the grid keeps the locations exact (autocast samples in
        # fp32 as well). The result holds, per head, the C/heads channels of each query's samples:
        # (B*heads, C/heads, L, points).
        sampled = F.grid_sample(v.to(dtype), grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        out = (sampled * weights.to(sampled.dtype)).sum(dim=-1)  # (B*heads, C/heads, L)
        out = out.view(B, C, L).transpose(1, 2)  # (B, L, C)
        return self.output_proj(out)


class FlowAwareDeformableAttention(DeformableAttention):
    """FADA: deformable attention whose sampling offsets also see the backward flow, Δp' = W · concat(flow, Q).

    The flow enters only the offset projection, as two raw input channels in front of the query (columns 0, 1 of
    `sampling_offsets.weight` are dx, dy); it is not added to the reference points or offsets and does not touch the
    attention weights. Those columns start at zero, so the flow is ignored at init and its use is learned.
    """

    def __init__(self, *, embed_dim: int, heads: int, points: int) -> None:
        super().__init__(embed_dim=embed_dim, heads=heads, points=points, offset_extra_dim=2)

    def forward(  # type: ignore[override]  # the flow is required here, where the base's extra input is optional
        self, query: Tensor, reference_points: Tensor, value: Tensor, flow: Tensor
    ) -> Tensor:
        """query (B, L, C), reference_points (B, L, 2), value (B, C, H, W), flow (B, L, 2) backward flow in cells
        (dx, dy) at each query's cell -> (B, L, C), without the residual."""
        return self._attend(query, reference_points, value, flow)
