"""Temporal BEV encoder (paper §3.1): T_in frames of inputs -> the present-frame BEV feature F0 [B, C, H, W].

Two inputs: "cameras" (a backbone, ResNet-style from scratch or EfficientNet-Lite0 from ImageNet, then kind
"bevdet4d": LSS + ego-motion aligned fusion; kind "bevformer": BEV queries with spatial cross-attention and
temporal self-attention) and "oracle-bev" (ground-truth past occupancy, the perfect-perception track, whatever
the kind). build_encoder picks one from the config.
"""

from __future__ import annotations

from torch import nn

from fiptr.config import ModelConfig
from fiptr.model.encoder.backbone import BasicBlock, LSSNeck, ResNetBackbone
from fiptr.model.encoder.bevformer import BEVFormerEncoder, SpatialCrossAttention, project_to_cameras
from fiptr.model.encoder.camera import CameraBEVEncoder
from fiptr.model.encoder.lss import LSSViewTransformer, depth_loss, depth_targets
from fiptr.model.encoder.oracle import OracleBEVEncoder
from fiptr.model.encoder.temporal import BEVResidualEncoder, TemporalFusion, warp_to_present
from simdata.geometry import BEVGrid

__all__ = [
    "BEVFormerEncoder",
    "BEVResidualEncoder",
    "BasicBlock",
    "CameraBEVEncoder",
    "LSSNeck",
    "LSSViewTransformer",
    "OracleBEVEncoder",
    "ResNetBackbone",
    "SpatialCrossAttention",
    "TemporalFusion",
    "build_encoder",
    "depth_loss",
    "depth_targets",
    "project_to_cameras",
    "warp_to_present",
]


def build_encoder(cfg: ModelConfig, grid: BEVGrid, image_hw: tuple[int, int], past_frames: int) -> nn.Module:
    """The encoder that cfg.encoder.input names; its forward(batch) returns at least {"bev": [B, embed_dim, H, W]}."""
    enc = cfg.encoder
    if enc.input == "oracle-bev":
        return OracleBEVEncoder(embed_dim=cfg.embed_dim, past_frames=past_frames)
    if enc.kind == "bevformer":
        return BEVFormerEncoder(cfg=enc, embed_dim=cfg.embed_dim, grid=grid, image_hw=image_hw, past_frames=past_frames)
    return CameraBEVEncoder(cfg=enc, embed_dim=cfg.embed_dim, grid=grid, image_hw=image_hw, past_frames=past_frames)
