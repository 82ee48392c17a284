"""From raw decoder outputs to what the metrics and pictures read: instance id maps and decoded boxes.

No post-processing beyond the paper's: score-weighted masks, one threshold, the arg-max query per cell. A
query's id is its index + 1 in every frame, so instance ids are consistent over time by construction.
"""

from __future__ import annotations

import torch
from torch import Tensor

from fiptr.model.box_coder import decode_boxes


def score_weighted_masks(pred_logits: Tensor, pred_masks: Tensor) -> Tensor:
    """P[b, q, t] = s_q * sigmoid(mask logit of q at t), s_q the max over classes of sigmoid(class logit).

    pred_logits (B, Q, K), pred_masks (B, Q, T, H, W) logits -> (B, Q, T, H, W) fp32."""
    scores = pred_logits.float().sigmoid().amax(-1)  # (B, Q)
    return scores[:, :, None, None, None] * pred_masks.float().sigmoid()


def predict_instances(pred_logits: Tensor, pred_masks: Tensor, threshold: float = 0.3) -> Tensor:
    """Instance id maps from class and mask logits.

    P[q, t] = s_q * sigmoid(mask logit of q at t) with s_q = max over classes of sigmoid(class logit); a cell is
    foreground where max_q P > threshold and then takes the id argmax_q P + 1.

    Args:
        pred_logits: (B, Q, K) class logits.
        pred_masks: (B, Q, T, H, W) mask logits.
        threshold: the paper's delta_m on the score-weighted probability.
    Returns:
        (B, T, H, W) int64 ids: 0 background, q + 1 for query q.
    """
    B, Q, T, H, W = pred_masks.shape
    if Q == 0:
        return torch.zeros((B, T, H, W), dtype=torch.int64, device=pred_masks.device)
    best, query = score_weighted_masks(pred_logits, pred_masks).max(dim=1)  # (B, T, H, W) each
    return torch.where(best > threshold, query + 1, torch.zeros_like(query))


def decode_detections(pred_logits: Tensor, pred_boxes: Tensor, score_threshold: float = 0.0) -> list[dict[str, Tensor]]:
    """One detection per query (its best class), kept where its score exceeds `score_threshold`.

    Args:
        pred_logits: (B, Q, K) class logits.
        pred_boxes: (B, Q, 10) box codes (fiptr.model.box_coder).
    Returns:
        B dicts, detections sorted by decreasing score: "boxes" (D, 9) (x, y, z, l, w, h, yaw, vx, vy) in metres
        and m/s in the present ego frame, "scores" (D,), "labels" (D,) int64, "queries" (D,) int64 query index.
    """
    probs = pred_logits.float().sigmoid()  # (B, Q, K)
    scores, labels = probs.max(-1)  # (B, Q) each
    boxes = decode_boxes(pred_boxes.float())  # (B, Q, 9)
    out = []
    for b in range(pred_logits.shape[0]):
        keep = torch.nonzero(scores[b] > score_threshold).flatten()  # (D,)
        keep = keep[scores[b, keep].argsort(descending=True)]
        out.append({"boxes": boxes[b, keep], "scores": scores[b, keep], "labels": labels[b, keep], "queries": keep})
    return out
