"""The encoder's auxiliary losses, for whichever family trains that encoder: depth supervision of LSS
(EncoderConfig.depth_supervision) and the t = 0 occupancy head (LossConfig.bev_seg)."""

from __future__ import annotations

from typing import Any

from torch import Tensor

from fiptr.config import ModelConfig
from fiptr.model.encoder import depth_loss
from fiptr.model.losses import CountMean, bev_segmentation_loss


def encoder_terms(outputs: dict[str, Any], batch: dict[str, Any], cfg: ModelConfig,
                  count_mean: CountMean | None = None) -> dict[str, Tensor]:  # fmt: skip
    """loss_depth (with depth_logits and depth supervision) and loss_bev_seg (with bev_seg_logits), unweighted."""
    terms: dict[str, Tensor] = {}
    enc = cfg.encoder
    if enc.depth_supervision and "depth_logits" in outputs and "depth" in batch:  # no depth without lidar (nuScenes)
        terms["loss_depth"] = depth_loss(outputs["depth_logits"], batch["depth"], depth_min_m=enc.depth_min_m,
                                         depth_max_m=enc.depth_max_m, count_mean=count_mean)  # fmt: skip
    if "bev_seg_logits" in outputs:
        terms["loss_bev_seg"] = bev_segmentation_loss(outputs["bev_seg_logits"], batch["instance"][:, 0] > 0,
                                                      count_mean)  # fmt: skip
    return terms
