"""Two-stage query selection (not in the paper; a convergence aid, `decoder.query_selection`): an objectness
heatmap on F0 picks the cells where the decoder's instance queries start, as Deformable DETR's two-stage variant
and DINO's mixed query selection do.

The heatmap is CenterNet's: a Gaussian of `sigma` cells around each target's centre, trained with its
penalty-reduced focal loss (`objectness_loss`). Its peaks (3 x 3 max-pool NMS, then the top Q) give each query its
first reference point and, through an MLP of the sine positional encoding there, its positional embedding; the
content half stays the learned embedding (DINO: content from the selected features would carry their noise).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fiptr.model.box_coder import BEVRange, centre_to_unit


class QuerySelection(nn.Module):
    """F0 (+ its positional encoding) -> objectness logits and the queries' first reference points and positions.

    Args:
        embed_dim: C.
        num_queries: Q, at most H * W.
    """

    def __init__(self, *, embed_dim: int, num_queries: int) -> None:
        super().__init__()
        self.num_queries = num_queries
        out = nn.Conv2d(embed_dim, 1, 1)
        prior = 0.01  # CenterNet's: every cell starts as background
        nn.init.constant_(out.bias, -math.log((1 - prior) / prior))  # type: ignore[arg-type]  # bias=True
        self.heatmap = nn.Sequential(nn.Conv2d(embed_dim, embed_dim, 3, padding=1), nn.ReLU(), out)
        self.pos_mlp = nn.Sequential(nn.Linear(embed_dim, embed_dim), nn.ReLU(), nn.Linear(embed_dim, embed_dim))

    def forward(self, f0: Tensor, pos_map: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """f0 [B, C, H, W] (positional encoding included), pos_map [1, C, H, W] the encoding alone ->
        objectness logits [B, H, W], reference points [B, Q, 2] normalised (x, y) (no gradient), query pos [B, Q, C].
        """
        B, C, H, W = f0.shape
        logits = self.heatmap(f0)[:, 0]  # (B, H, W)
        with torch.no_grad():
            score = logits.float()
            peak = score == F.max_pool2d(score[:, None], 3, stride=1, padding=1)[:, 0]
            # non-peaks rank after every peak, so Q distinct cells are chosen even where there are fewer peaks
            ranked = torch.where(peak, score, score - 1e4).flatten(1)  # (B, H*W)
            index = ranked.topk(self.num_queries, dim=1).indices  # (B, Q)
            rows, cols = index // W, index % W
            reference = torch.stack([(cols + 0.5) / W, (rows + 0.5) / H], dim=-1).float()  # (B, Q, 2)
        pos = pos_map.flatten(2).transpose(1, 2).expand(B, -1, -1)  # (B, H*W, C)
        pos = torch.gather(pos, 1, index[:, :, None].expand(-1, -1, C))  # (B, Q, C)
        return logits, reference, self.pos_mlp(pos)


def objectness_targets(centres_m: list[Tensor], bev_range: BEVRange, hw: tuple[int, int], sigma: float = 1.0) -> Tensor:
    """CenterNet heatmaps [B, H, W]: per sample the max over its targets of a Gaussian of `sigma` cells around
    the centre, exactly 1 at the cell that holds it. centres_m: B tensors [G, 2] of (x, y) in metres."""
    H, W = hw
    out = []
    for centres in centres_m:
        heat = torch.zeros(H, W, device=centres.device)
        if len(centres):
            unit = centre_to_unit(centres.float(), bev_range)  # (G, 2)
            col, row = unit[:, 0] * W - 0.5, unit[:, 1] * H - 0.5  # continuous cell coordinates
            rr = torch.arange(H, device=centres.device, dtype=torch.float32)[None, :, None]
            cc = torch.arange(W, device=centres.device, dtype=torch.float32)[None, None, :]
            gauss = torch.exp(-((rr - row[:, None, None]) ** 2 + (cc - col[:, None, None]) ** 2) / (2 * sigma**2))
            heat = gauss.amax(0)
            r0, c0 = row.round().long().clamp(0, H - 1), col.round().long().clamp(0, W - 1)
            heat[r0, c0] = 1.0
        out.append(heat)
    return torch.stack(out)


def objectness_loss(logits: Tensor, target: Tensor, num: float, *, alpha: float = 2.0, beta: float = 4.0) -> Tensor:
    """CenterNet's penalty-reduced focal loss of logits [B, H, W] against heatmaps [B, H, W], / num (targets)."""
    x = logits.float()
    p = x.sigmoid()
    pos = target.eq(1).float()
    pos_loss = -(1 - p).pow(alpha) * F.logsigmoid(x) * pos
    neg_loss = -(1 - target).pow(beta) * p.pow(alpha) * F.logsigmoid(-x) * (1 - pos)
    return (pos_loss.sum() + neg_loss.sum()) / num
