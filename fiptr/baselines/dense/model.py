"""The dense baseline: the same temporal BEV encoder and a future predictor (CNN by default, as PowerBEV), then
per-frame dense heads; instance ids come from post-processing (fiptr.baselines.dense.postprocess)."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from fiptr.baselines.dense.losses import TERMS
from fiptr.baselines.dense.postprocess import predict_dense_instances
from fiptr.config import DenseConfig, ModelConfig
from fiptr.model.family import InstancePredictionModel
from fiptr.model.fiptr import build_encoder_and_predictor
from fiptr.model.stride import to_label_grid, to_predictor_grid
from simdata.config import DatasetConfig


class DenseHeads(nn.Module):
    """Per frame (weights shared over time, as FIERY's decoder): conv3x3-ReLU-conv1x1 heads for segmentation,
    centerness, offset. features [B, T, C, H, W] -> seg_logits [B, T, H, W], centerness [B, T, H, W] in [0, 1],
    offset [B, T, 2, H, W] in cells (dx, dy)."""

    def __init__(self, embed_dim: int) -> None:
        super().__init__()

        def head(out: int) -> nn.Sequential:
            return nn.Sequential(nn.Conv2d(embed_dim, embed_dim, 3, padding=1), nn.ReLU(inplace=True),
                                 nn.Conv2d(embed_dim, out, 1))  # fmt: skip

        self.seg, self.centerness, self.offset = head(1), head(1), head(2)

    def forward(self, features: Tensor) -> dict[str, Tensor]:
        B, T = features.shape[:2]
        x = features.flatten(0, 1)
        return {
            "seg_logits": self.seg(x).view(B, T, *x.shape[-2:]),
            "centerness": torch.sigmoid(self.centerness(x)).view(B, T, *x.shape[-2:]),
            "offset": self.offset(x).view(B, T, 2, *x.shape[-2:]),
        }


class DenseBaseline(InstancePredictionModel):
    """forward(batch) -> seg_logits [B, T, H, W], centerness [B, T, H, W], offset [B, T, 2, H, W] (cells),
    pred_flow [B, T_out, 2, H, W] (backward flow of t = 1..T_out, cells), log_vars [4] (the loss weights' s_i),
    and for the camera track depth_logits; T = T_out + 1 frames, on the label grid."""

    thresholded = False  # foreground is p > 0.5, FIERY's

    def __init__(self, *, encoder: nn.Module, predictor: nn.Module, embed_dim: int, bev_stride: int,
                 dense: DenseConfig) -> None:  # fmt: skip
        super().__init__()
        self.encoder, self.predictor, self.heads = encoder, predictor, DenseHeads(embed_dim)
        self.bev_stride, self.dense = bev_stride, dense
        self.log_vars = nn.Parameter(torch.zeros(len(TERMS)))

    @property
    def instance_head(self) -> nn.Module:
        return self.heads

    def forward(self, batch: dict[str, Any]) -> dict[str, Any]:
        encoded = self.encoder(batch)
        bev, s = encoded["bev"], self.bev_stride
        predicted = self.predictor(to_predictor_grid(bev, s))
        # heads in fp32 whatever the autocast: bf16 centerness has plateaus, each of which the NMS takes for a centre
        with torch.autocast(bev.device.type, enabled=False):
            out = self.heads(predicted["features"].float())
        out["pred_flow"] = predicted["flow"].float()
        if s > 1:  # to the label grid; vectors in label cells
            for key, scale in (("seg_logits", 1), ("centerness", 1), ("offset", s), ("pred_flow", s)):
                out[key] = to_label_grid(out[key], s, scale=scale)
        if "depth_logits" in encoded:
            out["depth_logits"] = encoded["depth_logits"]
        out["log_vars"] = self.log_vars * 1  # through forward, so DDP sees the parameter used
        return out

    def instances(self, out: dict[str, Any], threshold: float = 0.3) -> Tensor:
        """Instance ids [B, T, H, W] by post-processing (`threshold` is FipTR's; the dense model uses p > 0.5)."""
        return predict_dense_instances(out, self.dense)

    def foreground_probability(self, out: dict[str, Any]) -> Tensor:
        """sigmoid of the segmentation head, which the post-processing thresholds at 0.5."""
        return out["seg_logits"].float().sigmoid()


def build_dense_model(cfg: ModelConfig, data: DatasetConfig) -> DenseBaseline:
    """The dense baseline on FipTR's encoder and predictor (cfg.predictor.kind; the suites set the CNN)."""
    encoder, predictor = build_encoder_and_predictor(cfg, data)
    return DenseBaseline(encoder=encoder, predictor=predictor, embed_dim=cfg.embed_dim, bev_stride=cfg.bev_stride,
                         dense=cfg.dense)  # fmt: skip
