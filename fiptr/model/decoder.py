"""Instance masks decoder: instance queries refined by deformable DETR decoder layers over F0, class and
box heads per layer (iterative box refinement), and per-frame mask heads that dot each query with F_t.

The per-frame modules (a query MLP and a context CNN per t) are separate unless `share_mask_heads`, the
paper's ablation. Only the last layer's queries make masks, as in the released code. Box heads, the reference
chain and the mask logits run in fp32 under autocast: a bf16 reference point in [0, 1] moves in steps of up to
0.4 m over a 100 m range, and its inverse sigmoid is coarser still.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from fiptr.model.attention import DeformableAttention
from fiptr.model.box_coder import CODE_SIZE, BEVRange, centre_to_metres
from fiptr.model.position import sine_positional_encoding
from fiptr.model.query_selection import QuerySelection


def inverse_sigmoid(x: torch.Tensor, eps: float = 1e-5) -> torch.Tensor:
    x = x.clamp(eps, 1 - eps)
    return torch.log(x / (1 - x))


class DecoderLayer(nn.Module):
    """Post-norm: self-attention -> LN -> deformable cross-attention over F0 -> LN -> FFN -> LN."""

    def __init__(self, *, embed_dim: int, heads: int, points: int, ffn_dim: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(embed_dim, heads, dropout=dropout, batch_first=True)
        self.cross_attn = DeformableAttention(embed_dim=embed_dim, heads=heads, points=points)
        self.ffn = nn.Sequential(
            nn.Linear(embed_dim, ffn_dim), nn.ReLU(), nn.Dropout(dropout), nn.Linear(ffn_dim, embed_dim)
        )
        self.norms = nn.ModuleList([nn.LayerNorm(embed_dim) for _ in range(3)])
        self.dropout = nn.Dropout(dropout)

    def forward(
        self, query: torch.Tensor, query_pos: torch.Tensor, reference: torch.Tensor, value: torch.Tensor
    ) -> torch.Tensor:
        """query, query_pos [B, Q, C]; reference [B, Q, 2] normalised (x, y); value [B, C, H, W] -> [B, Q, C]."""
        q = k = query + query_pos
        query = self.norms[0](query + self.dropout(self.self_attn(q, k, query, need_weights=False)[0]))
        query = self.norms[1](query + self.dropout(self.cross_attn(query + query_pos, reference, value)))
        return self.norms[2](query + self.dropout(self.ffn(query)))


class DetectionHeads(nn.Module):
    """Class logits [.., K] (sigmoid, focal prior) and a raw box regression [.., 10] for one decoder layer."""

    def __init__(self, *, embed_dim: int, num_classes: int) -> None:
        super().__init__()
        self.cls_out, self.reg_out = nn.Linear(embed_dim, num_classes), nn.Linear(embed_dim, CODE_SIZE)
        self.cls = nn.Sequential(
            nn.Linear(embed_dim, embed_dim), nn.LayerNorm(embed_dim), nn.ReLU(),
            nn.Linear(embed_dim, embed_dim), nn.LayerNorm(embed_dim), nn.ReLU(), self.cls_out,
        )  # fmt: skip
        self.reg = nn.Sequential(
            nn.Linear(embed_dim, embed_dim), nn.ReLU(), nn.Linear(embed_dim, embed_dim), nn.ReLU(), self.reg_out
        )
        prior = 0.01  # focal-loss prior: start with every query saying "background"
        nn.init.constant_(self.cls_out.bias, -float(torch.log(torch.tensor((1 - prior) / prior))))
        nn.init.zeros_(self.reg_out.weight)
        nn.init.zeros_(self.reg_out.bias)

    def forward(self, query: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """[B, Q, C] -> class logits [B, Q, K], raw box regression [B, Q, 10]."""
        return self.cls(query), self.reg(query)


class ContextCNN(nn.Module):
    """Two residual blocks at full BEV resolution (the released code's CVT-style blocks): [B, C, H, W] -> same."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        half = max(channels // 2, 1)
        self.blocks = nn.ModuleList(
            nn.Sequential(
                nn.Conv2d(channels, half, 3, padding=1, bias=False),
                nn.BatchNorm2d(half),
                nn.ReLU(),
                nn.Conv2d(half, channels, 1, bias=False),
                nn.BatchNorm2d(channels),
            )  # fmt: skip
            for _ in range(2)
        )
        self.skips = nn.ModuleList(nn.Conv2d(channels, channels, 1) for _ in range(2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x0, out = x, x
        for i, (block, skip) in enumerate(zip(self.blocks, self.skips)):
            out = block(out) + skip(x0)  # the skip comes from the stack's input, as the released blocks
            out = F.relu(out) if i < len(self.blocks) - 1 else out
        return out


class MaskHead(nn.Module):
    """One frame's masks: logits[b, q, h, w] = MLP(query)[b, q] . ContextCNN(F_t)[b, :, h, w]."""

    def __init__(self, embed_dim: int) -> None:
        super().__init__()
        hidden = max(embed_dim // 2, 1)
        self.mlp = nn.Sequential(
            nn.Linear(embed_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, embed_dim)
        )
        self.context = ContextCNN(embed_dim)

    def forward(self, queries: torch.Tensor, bev: torch.Tensor) -> torch.Tensor:
        """queries [B, Q, C], bev [B, C, H, W] -> mask logits [B, Q, H, W] (fp32 whatever the autocast)."""
        context = self.context(bev)  # (B, C, H, W), the convolutions under autocast
        with torch.autocast(bev.device.type, enabled=False):
            return torch.einsum("bqc,bchw->bqhw", self.mlp(queries.float()), context.float())


class InstanceMasksDecoder(nn.Module):
    """Instance queries -> per-layer class/box predictions and per-frame masks.

    forward(features [B, T, C, H, W]) returns
        pred_logits [B, Q, K], pred_boxes [B, Q, 10] (last layer; box codes, centres in metres over `bev_range`),
        aux_outputs: list (layers - 1) of {"pred_logits", "pred_boxes"},
        pred_masks [B, Q, T, H, W] logits,
        and with query_selection objectness_logits [B, H, W] (fiptr.model.query_selection).

    `bev_hw` is (H, W) of the features; `f0_positional` adds a fixed sine positional encoding to F0 where the
    decoder reads it (cross-attention values and the t = 0 mask head; not in the released code, whose camera F0 is
    not translation invariant; fiptr.model.position says why the oracle track needs it). `query_selection` starts
    the queries at the peaks of an objectness heatmap on F0 instead of at learned reference points.
    """

    def __init__(
        self,
        *,
        embed_dim: int,
        num_queries: int,
        num_classes: int,
        frames: int,
        layers: int,
        heads: int,
        points: int,
        ffn_dim: int,
        bev_hw: tuple[int, int],
        bev_range: BEVRange,
        dropout: float = 0.1,
        share_mask_heads: bool = False,
        f0_positional: bool = True,
        query_selection: bool = False,
    ) -> None:
        super().__init__()
        self.selection = QuerySelection(embed_dim=embed_dim, num_queries=num_queries) if query_selection else None
        self.reference: nn.Linear | None = None
        if self.selection is None:
            self.query_embed = nn.Embedding(num_queries, 2 * embed_dim)  # (pos, content) halves
            self.reference = nn.Linear(embed_dim, 2)
            # Deformable DETR's init: PyTorch's default keeps the first reference points within a few metres of the
            # grid's centre (none reached its outer 10 m after 1,000 steps on small)
            nn.init.xavier_uniform_(self.reference.weight)
            nn.init.zeros_(self.reference.bias)
        else:
            self.query_embed = nn.Embedding(num_queries, embed_dim)  # content only: positions come from F0's peaks
        self.bev_range = bev_range
        self.f0_positional = f0_positional
        self.bev_pos: torch.Tensor  # (1, C, H, W), not saved: it follows from bev_hw
        self.register_buffer("bev_pos", sine_positional_encoding(*bev_hw, embed_dim)[None], persistent=False)
        layer = DecoderLayer(embed_dim=embed_dim, heads=heads, points=points, ffn_dim=ffn_dim, dropout=dropout)
        self.layers = nn.ModuleList(copy.deepcopy(layer) for _ in range(layers))
        self.heads = nn.ModuleList(DetectionHeads(embed_dim=embed_dim, num_classes=num_classes) for _ in range(layers))
        mask_heads = (
            [MaskHead(embed_dim)] * frames if share_mask_heads else [MaskHead(embed_dim) for _ in range(frames)]
        )
        self.mask_heads = nn.ModuleList(mask_heads)
        self.frames = frames

    def forward(self, features: torch.Tensor) -> dict[str, torch.Tensor | list[dict[str, torch.Tensor]]]:
        B, T, C, H, W = features.shape
        if T != self.frames:
            raise ValueError(f"decoder expects {self.frames} frames of BEV features, got {T}")
        if self.bev_pos.shape[-2:] != (H, W):
            raise ValueError(f"decoder was built for a {tuple(self.bev_pos.shape[-2:])} BEV map, got {(H, W)}")
        # unbind, not features[:, t] per frame: its backward stacks the frames' gradients, where T selects would
        # each fill a zero tensor of the whole [B, T, C, H, W] (5 such fills were ~6 % of a CPU training step)
        per_frame = features.unbind(1)
        f0 = per_frame[0] + self.bev_pos.to(features.dtype) if self.f0_positional else per_frame[0]
        device = features.device.type
        extra: dict[str, torch.Tensor] = {}
        if self.selection is None:
            assert self.reference is not None
            pos, query = self.query_embed.weight.unsqueeze(0).expand(B, -1, -1).split(C, dim=-1)  # (B, Q, C) each
            with torch.autocast(device, enabled=False):
                reference = self.reference(pos.float()).sigmoid()  # (B, Q, 2) normalised (x, y)
        else:
            query = self.query_embed.weight.unsqueeze(0).expand(B, -1, -1)  # (B, Q, C)
            extra["objectness_logits"], reference, pos = self.selection(f0, self.bev_pos)
        per_layer = []
        for layer, head in zip(self.layers, self.heads):
            query = layer(query, pos, reference, f0)
            with torch.autocast(device, enabled=False):
                logits, reg = head(query.float())  # (B, Q, K), (B, Q, 10)
                centre = (reg[..., :2] + inverse_sigmoid(reference)).sigmoid()  # (B, Q, 2) normalised
                boxes = torch.cat([centre_to_metres(centre, self.bev_range), reg[..., 2:]], dim=-1)
            per_layer.append({"pred_logits": logits, "pred_boxes": boxes})
            reference = centre.detach()  # iterative refinement; no gradient through the reference chain
        frames = [f0, *per_frame[1:]]
        masks = torch.stack([head(query, frames[t]) for t, head in enumerate(self.mask_heads)], dim=2)
        return {**per_layer[-1], "aux_outputs": per_layer[:-1], "pred_masks": masks, **extra}
