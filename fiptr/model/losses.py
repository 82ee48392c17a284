"""The training criterion: unweighted loss terms on matched queries, and the one place that weights them.

`SetCriterion` matches the last decoder layer with future instance matching and each auxiliary layer with its
own detection-only matching, then returns one term per loss (DETR's habit). `weighted_sum` applies the
`LossConfig` weights; nothing else does, so logs and ablations see the raw terms.

Normalisation (the released code's): classification, box, mask and dice terms are divided by the number of
matched instances, clamped to >= 1; the flow term by its foreground and background cell counts. Under
torch.distributed every count is replaced by its mean over ranks (`count_mean`), so that with gradients averaged
over ranks the update does not depend on how the batch is split. The mask and dice terms are summed over the T
frames, as the released code sums its per-frame terms.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fiptr.config import MASK_LOSSES, LossConfig, MatcherConfig
from fiptr.model.box_coder import CODE_WEIGHTS, BEVRange
from fiptr.model.matcher import FutureInstanceMatcher, Indices, build_matcher
from fiptr.model.query_selection import objectness_loss, objectness_targets
from fiptr.model.stride import to_label_grid

Matcher = Callable[[dict[str, Tensor], list[dict[str, Tensor]]], Indices]
CountMean = Callable[[Tensor], Tensor]  # a per-rank count -> its mean over ranks


def identity_count(count: Tensor) -> Tensor:
    """The count_mean of one process: a count is its own mean."""
    return count


def sigmoid_focal_loss(logits: Tensor, targets: Tensor, *, alpha: float = 0.25, gamma: float = 2.0) -> Tensor:
    """Elementwise sigmoid focal loss alpha_t (1 - p_t)^gamma BCE (mmdet / torchvision) for 0/1 targets, no reduction.

    Written with the logit signed by the target, z = logit (1 - 2 target), for which 1 - p_t = sigmoid(z) and
    BCE = softplus(z): a third of the elementwise passes of the textbook form, which matters on the
    (matched queries, T, H, W) mask volume every step. Same shapes in and out.
    """
    z = logits * (1 - 2 * targets)
    alpha_t = (1 - alpha) + (2 * alpha - 1) * targets  # alpha on positives, 1 - alpha on negatives
    return alpha_t * z.sigmoid().pow(gamma) * F.softplus(z)


def paired_dice_loss(mask_logits: Tensor, tgt_masks: Tensor, *, eps: float = 1.0) -> Tensor:
    """Dice loss of matched (query, target) pairs per frame.

    Args:
        mask_logits: (M, T, H, W) logits of the matched queries.
        tgt_masks: (M, T, H, W) their targets' 0/1 masks.
    Returns:
        (M, T) 1 - (2 sum p g + eps) / (sum p + sum g + eps) over the cells of each frame.
    """
    p = mask_logits.flatten(2).sigmoid()  # (M, T, HW)
    g = tgt_masks.flatten(2)  # (M, T, HW)
    return 1 - (2 * (p * g).sum(-1) + eps) / (p.sum(-1) + g.sum(-1) + eps)


def _batch_indices(indices: Indices, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
    """Flatten per-sample matches to (sample, query, target) index vectors of length M, on `device`."""
    batch = torch.cat([torch.full_like(src, b) for b, (src, _) in enumerate(indices)]).to(device)
    src = torch.cat([src for src, _ in indices]).to(device)
    tgt = torch.cat([tgt for _, tgt in indices]).to(device)
    return batch, src, tgt


class SetCriterion(nn.Module):
    """Unweighted FipTR losses. Keys of `forward`'s dict:

    loss_cls, loss_box: focal classification over all queries and classes / L1 box code (matched queries);
    loss_mask, loss_dice: per-cell focal (or BCE) and dice on the matched queries' masks over all T frames;
    loss_flow: smooth L1 on the backward flow, foreground and background means apart, summed over steps;
    loss_cls_{i}, loss_box_{i}: the detection terms of auxiliary decoder layer i, with its own matching;
    loss_objectness: with two-stage query selection, CenterNet's focal loss of the objectness heatmap (needs
        `bev_range`, the range the box centres and the heatmap cover).
    Mask terms need "pred_masks"; the flow term needs "pred_flow" and a flow target; absent inputs give no key.
    """

    code_weights: Tensor  # (10,) buffer, so it follows the module's device

    def __init__(
        self,
        *,
        num_classes: int,
        matcher: Matcher,
        aux_matcher: Matcher | None = None,
        mask_loss: str = "focal",
        code_weights: Sequence[float] = CODE_WEIGHTS,
        focal_alpha: float = 0.25,
        focal_gamma: float = 2.0,
        dice_eps: float = 1.0,
        bev_range: BEVRange | None = None,
    ) -> None:
        super().__init__()
        if mask_loss not in MASK_LOSSES:
            raise ValueError(f"mask_loss must be one of {', '.join(MASK_LOSSES)}, got {mask_loss!r}")
        if aux_matcher is None:
            # the aux layers have no masks: the same detection costs, without the dice term
            costs = (
                {"cost_class": matcher.cost_class, "cost_box": matcher.cost_box}
                if isinstance(matcher, FutureInstanceMatcher)
                else {}
            )
            aux_matcher = FutureInstanceMatcher(mode="none", **costs)
        self.num_classes = num_classes
        self.matcher = matcher
        self.aux_matcher = aux_matcher
        self.mask_loss = mask_loss
        self.focal_alpha = focal_alpha
        self.focal_gamma = focal_gamma
        self.dice_eps = dice_eps
        self.bev_range = bev_range
        self.register_buffer("code_weights", torch.tensor(code_weights, dtype=torch.float32), persistent=False)
        self.last_indices: Indices = []  # the final layer's matches of the latest forward, for inspection

    # -- one method per loss ---------------------------------------------------------------------------------

    def loss_cls(self, logits: Tensor, targets: list[dict[str, Tensor]], indices: Indices, num: float) -> Tensor:
        """Sigmoid focal over (B, Q, K) logits: one-hot targets for matched queries, all-zero for the rest."""
        batch, src, _ = _batch_indices(indices, logits.device)
        labels = self._gather(targets, "labels", indices).to(logits.device)  # (M,)
        onehot = torch.zeros(logits.shape, dtype=torch.float32, device=logits.device)  # (B, Q, K)
        onehot[batch, src, labels] = 1.0
        loss = sigmoid_focal_loss(logits.float(), onehot, alpha=self.focal_alpha, gamma=self.focal_gamma)
        return loss.sum() / num

    def loss_box(self, boxes: Tensor, targets: list[dict[str, Tensor]], indices: Indices, num: float) -> Tensor:
        """L1 on the (B, Q, 10) box codes of matched queries, each dim weighted by `code_weights`."""
        batch, src, _ = _batch_indices(indices, boxes.device)
        pred = boxes[batch, src].float()  # (M, 10)
        target = self._gather(targets, "boxes", indices).to(pred)  # (M, 10)
        return ((pred - target).abs() * self.code_weights).sum() / num

    def loss_masks(
        self, masks: Tensor, targets: list[dict[str, Tensor]], indices: Indices, num: float, stride: int = 1
    ) -> dict[str, Tensor]:
        """Per-cell focal/BCE (mean over the H x W cells of a frame) and dice of matched queries' (B, Q, T, H, W)
        mask logits, both summed over frames and matched queries, / num. With stride > 1 `masks` are on a grid
        `stride` times coarser than the targets' and the matched ones are upsampled first (stride.to_label_grid)."""
        batch, src, _ = _batch_indices(indices, masks.device)
        # (M, T, H, W); only matched queries: unmatched ones get no mask loss
        pred = to_label_grid(masks[batch, src].float(), stride)
        target = self._gather(targets, "masks", indices).to(pred)  # (M, T, H, W)
        if pred.numel() == 0:
            zero = masks.sum() * 0.0  # keeps the graph, so every parameter still gets a (zero) gradient
            return {"loss_mask": zero, "loss_dice": zero}
        if self.mask_loss == "focal":
            per_cell = sigmoid_focal_loss(pred, target, alpha=self.focal_alpha, gamma=self.focal_gamma)
        else:
            per_cell = F.binary_cross_entropy_with_logits(pred, target, reduction="none")
        loss_mask = per_cell.flatten(2).mean(-1).sum() / num  # mean over cells, sum over (M, T)
        loss_dice = paired_dice_loss(pred, target, eps=self.dice_eps).sum() / num
        return {"loss_mask": loss_mask, "loss_dice": loss_dice}

    # -- the whole criterion ---------------------------------------------------------------------------------

    def forward(
        self,
        outputs: dict,
        targets: list[dict[str, Tensor]],
        flow: Tensor | None = None,
        flow_mask: Tensor | None = None,
        count_mean: CountMean | None = None,
    ) -> dict[str, Tensor]:
        """Unweighted loss terms (keys in the class docstring).

        Args:
            outputs: "pred_logits" (B, Q, K), "pred_boxes" (B, Q, 10), optional "pred_masks" (B, Q, T, H, W),
                "pred_flow" (B, T_out, 2, H, W) and "aux_outputs" (list of {"pred_logits", "pred_boxes"}).
            targets: B dicts with "labels" (G,), "boxes" (G, 10), "masks" (G, T, H, W); G may be 0.
            flow: (B, T_out, 2, H, W) target backward flow in cells; flow_mask: (B, T_out, H, W) its foreground.
            count_mean: maps a local count tensor to its mean over ranks (fiptr.distributed.Context.count_mean);
                None in one process.
        """
        # before matching, whose class cost would index past K first (a bare IndexError); one check, not one a target
        labels = torch.cat([t["labels"] for t in targets]) if targets else torch.zeros(0)
        if labels.numel() and not 0 <= int(labels.min()) <= int(labels.max()) < self.num_classes:
            raise ValueError(f"target labels must lie in [0, {self.num_classes}), got {labels.tolist()}")
        indices = self.matcher(outputs, targets)
        self.last_indices = indices
        local = torch.tensor(float(sum(len(src) for src, _ in indices)))
        num = max(float((count_mean or identity_count)(local)), 1.0)

        losses = {
            "loss_cls": self.loss_cls(outputs["pred_logits"], targets, indices, num),
            "loss_box": self.loss_box(outputs["pred_boxes"], targets, indices, num),
        }
        if "pred_masks_coarse" in outputs:  # FipTR in training mode with bev_stride > 1
            losses.update(self.loss_masks(outputs["pred_masks_coarse"], targets, indices, num, outputs["mask_stride"]))
        elif "pred_masks" in outputs:
            losses.update(self.loss_masks(outputs["pred_masks"], targets, indices, num))
        if flow is not None and "pred_flow" in outputs:
            if flow_mask is None:
                raise ValueError("a flow target needs its flow_mask (which cells are foreground)")
            losses["loss_flow"] = flow_loss(outputs["pred_flow"], flow, flow_mask, count_mean)
        if "objectness_logits" in outputs:
            if self.bev_range is None:
                raise ValueError("the objectness loss needs the criterion's bev_range")
            logits = outputs["objectness_logits"]  # (B, H, W)
            heat = objectness_targets([t["boxes"][:, :2].to(logits.device) for t in targets], self.bev_range,
                                      tuple(logits.shape[-2:]))  # fmt: skip
            losses["loss_objectness"] = objectness_loss(logits, heat, num)
        for i, aux in enumerate(outputs.get("aux_outputs", [])):
            aux_indices = self.aux_matcher(aux, targets)
            # the same normaliser as the last layer: every layer sees the same instances
            losses[f"loss_cls_{i}"] = self.loss_cls(aux["pred_logits"], targets, aux_indices, num)
            losses[f"loss_box_{i}"] = self.loss_box(aux["pred_boxes"], targets, aux_indices, num)
        return losses

    # -- helpers ---------------------------------------------------------------------------------------------

    @staticmethod
    def _gather(targets: list[dict[str, Tensor]], key: str, indices: Indices) -> Tensor:
        """The matched targets' `key` entries, concatenated in match order: (M, ...)."""
        return torch.cat([t[key][tgt.to(t[key].device)] for t, (_, tgt) in zip(targets, indices)])


_AUX = re.compile(r"^(loss_cls|loss_box)_\d+$")
_WEIGHT_FIELDS = {
    "loss_cls": "cls",
    "loss_box": "box",
    "loss_mask": "mask",
    "loss_dice": "dice",
    "loss_flow": "flow",
    "loss_depth": "depth",
    "loss_bev_seg": "bev_seg",
    "loss_objectness": "objectness",
}


def flow_loss(pred_flow: Tensor, flow: Tensor, flow_mask: Tensor, count_mean: CountMean | None = None) -> Tensor:
    """Smooth L1 (beta 1) on the backward flow, foreground and background averaged apart, summed over steps.

    Args:
        pred_flow: (B, T_out, 2, H, W) predicted backward flow in cells.
        flow: (B, T_out, 2, H, W) target flow; only read on foreground cells (background target is 0).
        flow_mask: (B, T_out, H, W) bool, True on foreground (instance) cells.
        count_mean: maps the local cell counts to their mean over ranks (identity when None).
    Returns:
        scalar sum over steps of (fg mean + bg mean); a step with no fg (or no bg) adds 0 for that part.
    """
    fg = flow_mask.bool()[:, :, None].expand_as(pred_flow)  # (B, T_out, 2, H, W): both channels count
    pred = pred_flow.float()
    target = torch.where(fg, flow.to(pred), torch.zeros_like(pred))  # bg is supervised to 0, whatever it holds
    per_elem = F.smooth_l1_loss(pred, target, reduction="none", beta=1.0)  # (B, T_out, 2, H, W)
    dims = (0, 2, 3, 4)  # pool each step over the batch, channels and cells
    fgf = fg.float()
    counts = torch.stack([fgf.sum(dims), (1 - fgf).sum(dims)])  # (2, T_out)
    counts = (count_mean or identity_count)(counts).clamp_min(1.0)
    # sum / count.clamp(1) is 0 for an empty part and keeps the graph, with no data-dependent branch
    fg_mean = (per_elem * fgf).sum(dims) / counts[0]  # (T_out,)
    bg_mean = (per_elem * (1 - fgf)).sum(dims) / counts[1]  # (T_out,)
    return (fg_mean + bg_mean).sum()


def weighted_sum(losses: dict[str, Tensor], cfg: LossConfig) -> Tensor:
    """The total training loss: each term times its `LossConfig` weight, the only place weights are applied.

    Aux terms loss_cls_{i} / loss_box_{i} take the cls / box weights, and are left out when `cfg.aux` is False.
    An unknown key is an error, so a new term cannot be silently left out of the total.
    """
    total: Tensor | None = None
    for key, value in losses.items():
        aux = _AUX.match(key)
        if aux and not cfg.aux:
            continue
        base = aux.group(1) if aux else key
        if base not in _WEIGHT_FIELDS:
            raise KeyError(f"no LossConfig weight for loss term {key!r}")
        term = getattr(cfg, _WEIGHT_FIELDS[base]) * value
        total = term if total is None else total + term
    if total is None:
        raise ValueError("weighted_sum of no loss terms")
    return total


def bev_segmentation_loss(logits: Tensor, occupied: Tensor, count_mean: CountMean | None = None) -> Tensor:
    """Mean BCE over cells plus mean dice over samples of the auxiliary t = 0 occupancy head (LossConfig.bev_seg).

    Args:
        logits: (B, H, W) bev_seg_logits; occupied: (B, H, W) bool, a target instance covers the cell.
        count_mean: under torch.distributed, maps the local cell and sample counts to their means over ranks.
    """
    g = occupied.to(logits.dtype)
    reduce = count_mean or identity_count
    cells, samples = reduce(torch.tensor([float(g.numel()), float(len(g))], device=logits.device))
    bce = F.binary_cross_entropy_with_logits(logits, g, reduction="sum") / cells
    dice = paired_dice_loss(logits[:, None], occupied[:, None])  # (B, 1)
    return bce + dice.sum() / samples


def build_set_criterion(matcher_cfg: MatcherConfig, loss_cfg: LossConfig, *, num_classes: int,
                        bev_range: BEVRange | None = None) -> SetCriterion:  # fmt: skip
    """The criterion from the config: future instance matching on the last layer, detection-only on aux layers."""
    return SetCriterion(num_classes=num_classes, matcher=build_matcher(matcher_cfg), mask_loss=loss_cfg.mask_loss,
                        bev_range=bev_range)  # fmt: skip
