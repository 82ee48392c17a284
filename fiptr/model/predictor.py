"""Flow-aware BEV predictor: from the present BEV map F_0 it predicts F_1..F_T_out and the backward flows, step by step,
with unified future BEV queries, a flow CNN per step and flow-aware deformable attention layers.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fiptr.model.attention import DeformableAttention, FlowAwareDeformableAttention


class ResidualConvBlock(nn.Module):
    """conv3x3-BN-ReLU-conv3x3-BN plus a 1x1 projection shortcut: (B, C_in, H, W) -> (B, C_out, H, W).

    `final_relu=False` leaves the output linear, so the last block of the flow CNN can emit signed flow.
    """

    def __init__(self, in_channels: int, out_channels: int, *, mid_channels: int, final_relu: bool = True) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, mid_channels, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(mid_channels)
        self.conv2 = nn.Conv2d(mid_channels, out_channels, 3, padding=1, bias=not final_relu)
        # No BatchNorm on a linear output: it would fix the flow's scale per batch (the released head does this).
        self.bn2: nn.Module = nn.BatchNorm2d(out_channels) if final_relu else nn.Identity()
        self.shortcut = nn.Conv2d(in_channels, out_channels, 1)
        self.final_relu = final_relu

    def forward(self, x: Tensor) -> Tensor:
        y = self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x))))) + self.shortcut(x)
        return F.relu(y) if self.final_relu else y


class FlowCNN(nn.Module):
    """The flow prediction module: two residual conv blocks, F_{t-1} (B, C, H, W) -> backward flow (B, 2, H, W) in
    cells, channels (dx, dy) = (columns, rows); cell p of F_t corresponds to cell p + flow[p] of F_{t-1}."""

    def __init__(self, *, in_channels: int, hidden_channels: int) -> None:
        super().__init__()
        self.block1 = ResidualConvBlock(in_channels, hidden_channels, mid_channels=hidden_channels)
        self.block2 = ResidualConvBlock(hidden_channels, 2, mid_channels=hidden_channels, final_relu=False)

    def forward(self, bev: Tensor) -> Tensor:
        return self.block2(self.block1(bev))  # (B, 2, H, W)


class FuturePredictorLayer(nn.Module):
    """One post-norm predictor layer: attention -> dropout + residual -> LayerNorm -> FFN + residual -> LayerNorm.

    The positional encoding is added to the query before attention and, as in the released code, the residual is taken
    from query + pos, so the encoding is re-injected at every layer.
    """

    def __init__(
        self, *, embed_dim: int, heads: int, points: int, ffn_dim: int, use_flow: bool, dropout: float
    ) -> None:
        super().__init__()
        self.use_flow = use_flow
        self.attn: DeformableAttention
        if use_flow:
            self.attn = FlowAwareDeformableAttention(embed_dim=embed_dim, heads=heads, points=points)
        else:
            self.attn = DeformableAttention(embed_dim=embed_dim, heads=heads, points=points)
        self.dropout = nn.Dropout(dropout)
        self.norm1 = nn.LayerNorm(embed_dim)
        self.ffn = nn.Sequential(
            nn.Linear(embed_dim, ffn_dim),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(ffn_dim, embed_dim),
            nn.Dropout(dropout),
        )
        self.norm2 = nn.LayerNorm(embed_dim)

    def forward(self, query: Tensor, pos: Tensor, reference_points: Tensor, value: Tensor, flow: Tensor) -> Tensor:
        """query (B, L, C), pos (1 or B, L, C), reference_points (1 or B, L, 2), value (B, C, H, W),
        flow (B, L, 2) in cells -> (B, L, C). Without use_flow the flow is ignored."""
        q = query + pos
        if self.use_flow:
            attended = self.attn(q, reference_points, value, flow)
        else:
            attended = self.attn(q, reference_points, value)
        x = self.norm1(q + self.dropout(attended))
        return self.norm2(x + self.ffn(x))


class FlowAwareBEVPredictor(nn.Module):
    """Predicts the future BEV maps F_1..F_T_out from F_0, one step at a time.

    For t = 1..T_out: flow_t = FlowCNN_t(F_{t-1}); the unified future queries Q (one learned (H*W, C) tensor, the same
    at every step, expanded over the batch) go through `layers` layers of their own, each attending to F_{t-1} around
    the fixed cell centres, guided by flow_t (FADA) unless use_flow is False; F_t is the result reshaped to a map.

    Args:
        embed_dim: C (even: half the positional encoding is the column embedding, half the row embedding).
        bev_hw: (H, W) of the BEV maps.
        future_frames: T_out.
        layers: predictor layers per future step (layers x T_out distinct layers in all).
        heads, points: of each deformable attention.
        ffn_dim: hidden width of each layer's FFN.
        use_flow: False turns FADA into vanilla deformable attention (the paper's ablation); the flow is still
            predicted and returned, for its loss.
        share_flow_cnn: one flow CNN for every step (ablation) instead of one per step.
        dropout: in the attention residual and the FFN.
    """

    def __init__(
        self,
        *,
        embed_dim: int,
        bev_hw: tuple[int, int],
        future_frames: int,
        layers: int,
        heads: int,
        points: int,
        ffn_dim: int,
        use_flow: bool = True,
        share_flow_cnn: bool = False,
        dropout: float = 0.1,
    ) -> None:
        super().__init__()
        if embed_dim % 2:
            raise ValueError(f"embed_dim must be even for the row/column positional encoding, got {embed_dim}")
        if future_frames < 1 or layers < 1:
            raise ValueError("future_frames and layers must be >= 1")
        H, W = bev_hw
        self.bev_hw = (H, W)
        self.future_frames = future_frames
        self.use_flow = use_flow
        self.share_flow_cnn = share_flow_cnn

        # nn.Embedding's N(0, 1) for the queries and mmdet's U(0, 1) for the positional encoding, as released.
        self.future_queries = nn.Parameter(torch.randn(H * W, embed_dim))  # (H*W, C)
        self.col_embed = nn.Parameter(torch.rand(W, embed_dim // 2))  # (W, C/2): channels 0..C/2-1 encode x
        self.row_embed = nn.Parameter(torch.rand(H, embed_dim // 2))  # (H, C/2): channels C/2..C-1 encode y

        # The fixed cell centres (x, y), built once; not saved, as they follow from bev_hw.
        self.reference_points: Tensor  # (1, H*W, 2)
        rows = (torch.arange(H, dtype=torch.float32) + 0.5) / H
        cols = (torch.arange(W, dtype=torch.float32) + 0.5) / W
        ref_y, ref_x = torch.meshgrid(rows, cols, indexing="ij")  # (H, W) each
        self.register_buffer(
            "reference_points", torch.stack([ref_x, ref_y], dim=-1).view(1, H * W, 2), persistent=False
        )

        n_flow_cnns = 1 if share_flow_cnn else future_frames
        self.flow_cnns = nn.ModuleList(
            FlowCNN(in_channels=embed_dim, hidden_channels=max(embed_dim // 2, 8)) for _ in range(n_flow_cnns)
        )
        # Flat, as released: layer (t - 1) * layers + j is depth j of step t; none is shared across steps.
        self.layers_per_step = layers
        self.layers = nn.ModuleList(
            FuturePredictorLayer(
                embed_dim=embed_dim, heads=heads, points=points, ffn_dim=ffn_dim, use_flow=use_flow, dropout=dropout
            )
            for _ in range(layers * future_frames)
        )

    def flow_cnn(self, t: int) -> FlowCNN:
        """The flow CNN of future step t in 1..T_out."""
        module = self.flow_cnns[0 if self.share_flow_cnn else t - 1]
        assert isinstance(module, FlowCNN)
        return module

    def step_layers(self, t: int) -> nn.ModuleList:
        """The predictor layers of future step t in 1..T_out, in order."""
        n = self.layers_per_step
        return self.layers[(t - 1) * n : t * n]

    def positional_encoding(self) -> Tensor:
        """(H*W, C) learned encoding of cell (i, j) at index i*W + j: concat(col_embed[j], row_embed[i])."""
        H, W = self.bev_hw
        C2 = self.col_embed.shape[1]
        col = self.col_embed[None, :, :].expand(H, W, C2)  # (H, W, C/2)
        row = self.row_embed[:, None, :].expand(H, W, C2)  # (H, W, C/2)
        return torch.cat([col, row], dim=-1).view(H * W, 2 * C2)

    def forward(self, f0: Tensor) -> dict[str, Tensor]:
        """f0: (B, C, H, W) present BEV map.

        Returns:
            features: (B, T_out + 1, C, H, W), F_0 (f0 itself) then F_1..F_T_out.
            flow: (B, T_out, 2, H, W) predicted backward flow of steps 1..T_out, in cells, channels (dx, dy).
        """
        B, C, H, W = f0.shape
        if (H, W) != self.bev_hw:
            raise ValueError(f"expected a {self.bev_hw} BEV map, got {(H, W)}")
        pos = self.positional_encoding()[None]  # (1, H*W, C), broadcast over the batch
        queries0 = self.future_queries[None].expand(B, H * W, C)  # (B, H*W, C)

        features, flows = [f0], []
        prev = f0
        for t in range(1, self.future_frames + 1):
            flow = self.flow_cnn(t)(prev)  # (B, 2, H, W)
            flow_tokens = flow.flatten(2).transpose(1, 2)  # (B, H*W, 2)
            # The unified queries restart from the same learned tensor at each step; only F_{t-1} and flow_t change.
            q = queries0
            for layer in self.step_layers(t):
                q = layer(q, pos, self.reference_points, prev, flow_tokens)
            prev = q.transpose(1, 2).reshape(B, C, H, W)  # (B, C, H, W)
            features.append(prev)
            flows.append(flow)
        return {"features": torch.stack(features, dim=1), "flow": torch.stack(flows, dim=1)}
