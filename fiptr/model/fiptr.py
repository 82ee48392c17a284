"""FipTR composed: temporal BEV encoder -> flow-aware BEV predictor -> instance masks decoder; and the
training targets built from a dataset batch."""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from fiptr.config import ModelConfig
from fiptr.model.box_coder import encode_boxes
from fiptr.model.decoder import InstanceMasksDecoder
from fiptr.model.encoder import build_encoder
from fiptr.model.predictor import FlowAwareBEVPredictor
from simdata.config import CLASSES, DatasetConfig
from simdata.geometry import BEVGrid


class FipTR(nn.Module):
    """forward(batch) -> the decoder's outputs (see InstanceMasksDecoder) plus
    pred_flow [B, T_out, 2, H, W] (backward flow of t = 1..T_out, cells) and, for the camera track,
    depth_logits [B, T_in, N, D, h', w']."""

    def __init__(self, *, encoder: nn.Module, predictor: FlowAwareBEVPredictor, decoder: InstanceMasksDecoder) -> None:
        super().__init__()
        self.encoder, self.predictor, self.decoder = encoder, predictor, decoder

    def forward(self, batch: dict[str, Any]) -> dict[str, Any]:
        encoded = self.encoder(batch)
        predicted = self.predictor(encoded["bev"])  # features (B, T, C, H, W), flow (B, T_out, 2, H, W)
        out = self.decoder(predicted["features"])
        out["pred_flow"] = predicted["flow"]
        if "depth_logits" in encoded:
            out["depth_logits"] = encoded["depth_logits"]
        return out


def build_model(cfg: ModelConfig, data: DatasetConfig) -> FipTR:
    grid = BEVGrid.from_config(data.grid)
    T_in, T_out = data.labels.past_frames, data.labels.future_frames
    image_hw = (data.camera.height_px, data.camera.width_px)
    p, d = cfg.predictor, cfg.decoder
    return FipTR(
        encoder=build_encoder(cfg, grid, image_hw, T_in),
        predictor=FlowAwareBEVPredictor(
            embed_dim=cfg.embed_dim, bev_hw=(grid.H, grid.W), future_frames=T_out, layers=p.layers, heads=p.heads,
            points=p.points, ffn_dim=p.ffn_dim, use_flow=p.use_flow, share_flow_cnn=p.share_flow_cnn, dropout=p.dropout,
        ),
        decoder=InstanceMasksDecoder(
            embed_dim=cfg.embed_dim, num_queries=d.queries, num_classes=len(CLASSES), frames=T_out + 1,
            layers=d.layers, heads=d.heads, points=d.points, ffn_dim=d.ffn_dim, dropout=d.dropout,
            share_mask_heads=d.share_mask_heads,
        ),
    )  # fmt: skip


def build_targets(batch: dict[str, Any], grid: BEVGrid) -> list[dict[str, torch.Tensor]]:
    """Per sample: labels [G], boxes [G, 10] (codes), masks [G, T, H, W] bool (instance == id at each t)."""
    targets = []
    for b, ids in enumerate(batch["instance_ids"]):
        instance = batch["instance"][b]  # (T, H, W)
        masks = instance.unsqueeze(0) == ids.to(instance.device).view(-1, 1, 1, 1)  # (G, T, H, W)
        targets.append(
            {"labels": batch["labels"][b], "boxes": encode_boxes(batch["boxes"][b].float(), grid), "masks": masks}
        )
    return targets
