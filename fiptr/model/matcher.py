"""Future instance matching: one Hungarian assignment of queries to ground-truth instances per sample.

The cost of pairing query q with instance g is the paper's detection cost on the present frame plus the dice
cost accumulated over the predicted frames, so one query owns one instance in every frame:

    cost = cost_class * focal(q, g) + cost_box * L1(box_q[:8], box_g[:8]) + cost_dice * sum_t dice(m_qt, m_gt)

mode "multi" sums the dice over t = 0..T-1 (the paper), "single" uses t = 0 only, "none" drops it (the
detection-only matching of the auxiliary decoder layers; then no masks are needed).
"""

from __future__ import annotations

import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor, nn

from fiptr.config import MATCHING, MatcherConfig
from fiptr.model.box_coder import MATCH_DIMS

Indices = list[tuple[Tensor, Tensor]]


def focal_class_cost(logits: Tensor, labels: Tensor, *, alpha: float = 0.25, gamma: float = 2.0) -> Tensor:
    """mmdet's FocalLossCost: the focal loss of calling the query positive minus that of calling it negative.

    Args:
        logits: (Q, K) class logits.
        labels: (G,) int64 class of each target.
    Returns:
        (Q, G) cost, unweighted.
    """
    eps = 1e-12  # as mmdet, so a saturated sigmoid gives a large finite cost rather than inf
    p = logits.sigmoid()  # (Q, K)
    neg = -(1 - p + eps).log() * (1 - alpha) * p.pow(gamma)
    pos = -(p + eps).log() * alpha * (1 - p).pow(gamma)
    return pos[:, labels] - neg[:, labels]  # (Q, G)


def box_l1_cost(pred_boxes: Tensor, tgt_boxes: Tensor) -> Tensor:
    """L1 distance over the first MATCH_DIMS code dims (no velocity). (Q, 10), (G, 10) -> (Q, G)."""
    return torch.cdist(pred_boxes[:, :MATCH_DIMS], tgt_boxes[:, :MATCH_DIMS], p=1)


def dice_cost(mask_logits: Tensor, tgt_masks: Tensor, *, eps: float = 1e-3) -> Tensor:
    """Dice cost of every (query, target) pair, summed over frames, without looping over pairs or cells.

    Args:
        mask_logits: (Q, T, H, W) mask logits.
        tgt_masks: (G, T, H, W) 0/1 masks (bool or float).
        eps: smoothing of numerator and denominator; 1e-3 as the released matcher.
    Returns:
        (Q, G) sum over t of 1 - (2 sum p g + eps) / (sum p + sum g + eps), with p = sigmoid(logit).
    """
    p = mask_logits.flatten(2).sigmoid()  # (Q, T, HW)
    g = tgt_masks.flatten(2).to(p.dtype)  # (G, T, HW)
    inter = torch.einsum("qtn,gtn->qgt", p, g)  # (Q, G, T): one batched matmul per frame
    denom = p.sum(-1)[:, None, :] + g.sum(-1)[None, :, :]  # (Q, G, T)
    return (1 - (2 * inter + eps) / (denom + eps)).sum(-1)  # (Q, G)


class FutureInstanceMatcher(nn.Module):
    """Hungarian matcher over the focal class, L1 box and multi-frame dice costs (see the module docstring)."""

    def __init__(
        self,
        *,
        cost_class: float = 2.0,
        cost_box: float = 0.25,
        cost_dice: float = 1.0,
        mode: str = "multi",
        focal_alpha: float = 0.25,
        focal_gamma: float = 2.0,
        dice_eps: float = 1e-3,
    ) -> None:
        super().__init__()
        if mode not in MATCHING:
            raise ValueError(f"mode must be one of {', '.join(MATCHING)}, got {mode!r}")
        self.cost_class = cost_class
        self.cost_box = cost_box
        self.cost_dice = cost_dice
        self.mode = mode
        self.focal_alpha = focal_alpha
        self.focal_gamma = focal_gamma
        self.dice_eps = dice_eps

    @torch.no_grad()
    def cost_matrices(self, outputs: dict[str, Tensor], targets: list[dict[str, Tensor]]) -> list[Tensor]:
        """The weighted (Q, G_b) cost matrix of every sample b, float32 on the outputs' device.

        Args:
            outputs: "pred_logits" (B, Q, K), "pred_boxes" (B, Q, 10), and for modes other than "none"
                "pred_masks" (B, Q, T, H, W).
            targets: B dicts with "labels" (G,), "boxes" (G, 10) and, unless mode is "none", "masks" (G, T, H, W).
        """
        logits = outputs["pred_logits"].float()  # (B, Q, K); float so bf16 outputs give exact costs
        boxes = outputs["pred_boxes"].float()  # (B, Q, 10)
        if len(targets) != logits.shape[0]:
            raise ValueError(f"got {len(targets)} targets for a batch of {logits.shape[0]}")
        costs = []
        for b, tgt in enumerate(targets):
            labels = tgt["labels"].to(logits.device)
            cost = self.cost_class * focal_class_cost(
                logits[b], labels, alpha=self.focal_alpha, gamma=self.focal_gamma
            ) + self.cost_box * box_l1_cost(boxes[b], tgt["boxes"].to(boxes))  # (Q, G)
            if self.mode != "none" and self.cost_dice != 0:
                masks = outputs["pred_masks"][b].float()  # (Q, T, H, W)
                tgt_masks = tgt["masks"].to(masks.device)  # (G, T, H, W)
                if tgt_masks.shape[1:] != masks.shape[1:]:
                    raise ValueError(
                        f"target masks {tuple(tgt_masks.shape)} do not fit predictions {tuple(masks.shape)}"
                    )
                if self.mode == "single":
                    masks, tgt_masks = masks[:, :1], tgt_masks[:, :1]
                cost = cost + self.cost_dice * dice_cost(masks, tgt_masks, eps=self.dice_eps)
            costs.append(cost)
        return costs

    @torch.no_grad()
    def forward(self, outputs: dict[str, Tensor], targets: list[dict[str, Tensor]]) -> Indices:
        """Match queries to targets; the one assignment holds for every frame.

        Args: as `cost_matrices`.
        Returns:
            B pairs (pred_idx, tgt_idx) of int64 CPU tensors of length min(Q, G_b), pred_idx increasing:
            query pred_idx[i] is assigned target tgt_idx[i]. Empty when the sample has no targets.
        """
        indices = []
        for cost in self.cost_matrices(outputs, targets):
            if cost.numel() == 0:
                indices.append((torch.zeros(0, dtype=torch.int64), torch.zeros(0, dtype=torch.int64)))
                continue
            cost = cost.cpu()
            if not torch.isfinite(cost).all():
                # scipy's own message ("cost matrix is infeasible") hides that the predictions went NaN
                raise ValueError("matching cost is not finite: the predictions contain NaN or inf")
            rows, cols = linear_sum_assignment(cost.numpy())
            indices.append((torch.as_tensor(rows, dtype=torch.int64), torch.as_tensor(cols, dtype=torch.int64)))
        return indices

    def extra_repr(self) -> str:
        return f"mode={self.mode!r}, cost_class={self.cost_class}, cost_box={self.cost_box}, cost_dice={self.cost_dice}"


def build_matcher(cfg: MatcherConfig) -> FutureInstanceMatcher:
    """The final layer's matcher from the config."""
    return FutureInstanceMatcher(
        cost_class=cfg.cost_class, cost_box=cfg.cost_box, cost_dice=cfg.cost_dice, mode=cfg.mode
    )
