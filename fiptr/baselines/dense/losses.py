"""The dense baseline's targets (from the instance maps, FIERY's definitions) and its losses.

Centerness: per frame and instance, g = exp(-d^2 / sigma^2) around the mean cell of the instance (FIERY's
sigma^2, not 2 sigma^2), the maximum over instances. Offset: on an instance's cells, its centre minus the cell
(dx, dy) = (columns, rows). The flow target is the dataset's backward flow. The terms are combined with FIERY's
learned uncertainty weights: sum_i exp(-s_i) L_i / 2 + s_i / 2, the s_i being model parameters.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fiptr.config import ModelConfig
from fiptr.model.auxiliary import encoder_terms
from fiptr.model.family import Criterion
from fiptr.model.losses import CountMean, flow_loss, identity_count, weighted_sum
from simdata.geometry import BEVGrid

TERMS = ("loss_seg", "loss_centerness", "loss_offset", "loss_flow")


def dense_targets(instance: Tensor, sigma_cells: float) -> dict[str, Tensor]:
    """instance [B, T, H, W] int ids (0 background) -> centerness [B, T, H, W], offset [B, T, 2, H, W],
    offset_mask [B, T, H, W] (instance cells) and centres [B, T, K, 2] (x, y) of ids 0..K-1 (unused ids: 0)."""
    B, T, H, W = instance.shape
    ids = instance.long().flatten(2)  # (B, T, H W)
    K = int(ids.max()) + 1 if ids.numel() else 1
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float32, device=instance.device),
                            torch.arange(W, dtype=torch.float32, device=instance.device), indexing="ij")  # fmt: skip
    xy = torch.stack([xs.flatten(), ys.flatten()], dim=-1)  # (H W, 2)
    sums = torch.zeros(B, T, K, 2, device=instance.device).scatter_add_(
        2, ids[..., None].expand(-1, -1, -1, 2), xy.expand(B, T, -1, 2).contiguous()
    )
    counts = torch.zeros(B, T, K, device=instance.device).scatter_add_(
        2, ids, torch.ones_like(ids, dtype=torch.float32)
    )
    present = counts > 0
    present[..., 0] = False  # background has no centre
    centres = torch.where(present[..., None], sums / counts.clamp_min(1)[..., None], torch.zeros_like(sums))
    d2 = (xy[None, None, None] - centres[:, :, :, None]).square().sum(-1)  # (B, T, K, H W)
    g = torch.exp(-d2 / sigma_cells**2) * present[..., None]
    centerness = g.amax(2).view(B, T, H, W)
    own = torch.gather(centres, 2, ids[..., None].expand(-1, -1, -1, 2))  # (B, T, H W, 2): each cell's centre
    mask = ids > 0
    offset = torch.where(mask[..., None], own - xy, torch.zeros_like(own))
    return {"centerness": centerness, "offset": offset.transpose(2, 3).reshape(B, T, 2, H, W),
            "offset_mask": mask.view(B, T, H, W), "centres": centres}  # fmt: skip


class DenseTerms(nn.Module):
    """forward(outputs, batch) -> the unweighted terms: weighted BCE segmentation over the hardest top_k_ratio of
    each frame's cells (FIERY's top-k), L2 centerness (summed over all
    cells, divided by the instance cells), L1 offset (instance cells), and FipTR's flow term
    (fiptr.model.losses.flow_loss) on t = 1..T_out."""

    def __init__(self, *, sigma_cells: float, seg_pos_weight: float, top_k_ratio: float = 0.25) -> None:
        super().__init__()
        self.sigma_cells, self.seg_pos_weight, self.top_k_ratio = sigma_cells, seg_pos_weight, top_k_ratio

    def forward(self, outputs: dict[str, Tensor], batch: dict[str, Tensor],
                count_mean: CountMean | None = None) -> dict[str, Tensor]:  # fmt: skip
        instance = batch["instance"]  # (B, T, H, W)
        tgt = dense_targets(instance, self.sigma_cells)
        fg = (instance > 0).float()
        weight = 1 + (self.seg_pos_weight - 1) * fg
        reduce = count_mean or identity_count
        # FIERY's top-k: only the hardest top_k_ratio of each frame's cells count (vehicles cover ~1 % of them)
        per_cell = F.binary_cross_entropy_with_logits(outputs["seg_logits"], fg, reduction="none") * weight
        k = max(1, round(self.top_k_ratio * per_cell[0, 0].numel()))
        seg = per_cell.flatten(2).topk(k, dim=-1).values.mean()
        m = tgt["offset_mask"][:, :, None].float()  # (B, T, 1, H, W)
        # L2 over every cell, but normalised by the instance cells: over all cells (~1 % of them vehicles) the
        # term is ~100x smaller, and in a short budget FIERY's learned weights cannot make that up (their s_i
        # move by lr per step): the head then stays below the centre threshold and no instance is found
        instance_cells = reduce(m.sum()).clamp_min(1.0)
        centerness = (outputs["centerness"] - tgt["centerness"]).square().sum() / instance_cells
        on = reduce(2 * m.sum()).clamp_min(1.0)  # both channels of every instance cell
        offset = ((outputs["offset"] - tgt["offset"]).abs() * m).sum() / on
        flow = flow_loss(outputs["pred_flow"], batch["flow"][:, 1:], batch["flow_mask"][:, 1:], count_mean)
        return {"loss_seg": seg, "loss_centerness": centerness, "loss_offset": offset, "loss_flow": flow}


def uncertainty_weighted(losses: dict[str, Tensor], log_vars: Tensor) -> Tensor:
    """FIERY's uncertainty weighting of the TERMS, log_vars [len(TERMS)] being the s_i."""
    return torch.stack([torch.exp(-log_vars[i]) * losses[k] / 2 + log_vars[i] / 2 for i, k in enumerate(TERMS)]).sum()


class DenseCriterion(Criterion):
    """The dense terms with FIERY's learned weights (outputs["log_vars"]), plus the encoder's auxiliary terms with
    their LossConfig weights; the centerness sigma in cells of the grid's."""

    def __init__(self, cfg: ModelConfig, grid: BEVGrid) -> None:
        super().__init__()
        d, self.cfg = cfg.dense, cfg
        self.terms = DenseTerms(sigma_cells=d.centre_sigma_m / grid.resolution_m, seg_pos_weight=d.seg_pos_weight,
                                top_k_ratio=d.seg_top_k_ratio)  # fmt: skip

    def forward(self, outputs: dict[str, Tensor], batch: dict[str, Tensor],
                count_mean: CountMean | None = None) -> tuple[Tensor, dict[str, Tensor]]:  # fmt: skip
        terms = self.terms(outputs, batch, count_mean)
        total = uncertainty_weighted(terms, outputs["log_vars"])
        extra = encoder_terms(outputs, batch, self.cfg, count_mean)
        if extra:
            total = total + weighted_sum(extra, self.cfg.loss)
        return total, {**terms, **extra}
