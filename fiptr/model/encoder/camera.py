"""The camera track's temporal BEV encoder (BEVDet4D variant): backbone + neck -> LSS per frame -> ego-motion
aligned fusion -> residual BEV encoder -> F0.
"""

from __future__ import annotations

import torch
from torch import nn

from fiptr.config import EncoderConfig
from fiptr.model.encoder.backbone import STRIDES, LSSNeck, build_backbone, feature_size
from fiptr.model.encoder.lss import LSSViewTransformer
from fiptr.model.encoder.temporal import BEVResidualEncoder, TemporalFusion, warp_to_present
from simdata.geometry import BEVGrid


class CameraBEVEncoder(nn.Module):
    """Surround images of T_in frames -> the present-frame BEV feature F0.

    Args:
        cfg: backbone widths, neck/BEV channels and depth bins.
        embed_dim: channels of F0.
        grid: the BEV grid.
        image_hw: camera image (h, w), pixels.
        past_frames: T_in.
    """

    def __init__(
        self, *, cfg: EncoderConfig, embed_dim: int, grid: BEVGrid, image_hw: tuple[int, int], past_frames: int
    ) -> None:
        super().__init__()
        self.cfg, self.past_frames = cfg, past_frames
        self.feat_hw = feature_size(image_hw, cfg.feature_stride)
        self.first_level = STRIDES.index(cfg.feature_stride)  # the neck fuses this backbone level and the coarser
        self.backbone = build_backbone(cfg)
        self.neck = LSSNeck(self.backbone.channels[self.first_level :], cfg.neck_channels)
        self.view_transformer = LSSViewTransformer(
            in_channels=cfg.neck_channels,
            bev_channels=cfg.bev_channels,
            depth_min_m=cfg.depth_min_m,
            depth_max_m=cfg.depth_max_m,
            depth_bins=cfg.depth_bins,
            grid=grid,
            image_hw=image_hw,
            feat_hw=self.feat_hw,
        )
        self.grid = grid
        self.fusion = TemporalFusion(in_channels=cfg.bev_channels, frames=past_frames, out_channels=embed_dim)
        self.bev_encoder = BEVResidualEncoder(embed_dim)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Reads batch "images" [B, T_in, N, 3, h, w] (uint8 0..255), "intrinsics" [B, T_in, N, 3, 3], "cam2ego"
        [B, T_in, N, 4, 4] and "ego_motion" [B, >= T_in, 4, 4] (the first T_in entries are t = -T_in + 1..0).

        Returns:
            "bev": F0 [B, embed_dim, H, W] in the present ego frame.
            "depth_logits": [B, T_in, N, D, h/s, w/s] (s = cfg.feature_stride), for depth_loss.
        """
        images = batch["images"]
        B, T, N = images.shape[:3]
        if T != self.past_frames:
            raise ValueError(f"CameraBEVEncoder was built for {self.past_frames} past frames, got {T}")
        # Every frame and camera in one backbone pass: one big batch instead of T_in N small ones.
        levels = self.backbone(images.flatten(0, 2))  # (B T N, c_i, h/s, w/s), s = 4..32
        feats = self.neck(*levels[self.first_level :])  # (B T N, neck_channels, h/s, w/s), s = feature_stride
        bev, depth_logits = self.view_transformer(
            feats, batch["intrinsics"].flatten(0, 1), batch["cam2ego"].flatten(0, 1)
        )  # (B T, C_bev, H, W), (B T, N, D, h/s, w/s)
        bev = bev.view(B, T, *bev.shape[1:])  # (B, T, C_bev, H, W)
        aligned = warp_to_present(bev, batch["ego_motion"][:, :T], self.grid)  # (B, T, C_bev, H, W)
        f0 = self.bev_encoder(self.fusion(aligned))  # (B, embed_dim, H, W)
        return {"bev": f0, "depth_logits": depth_logits.view(B, T, *depth_logits.shape[1:])}
