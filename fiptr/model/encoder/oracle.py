"""The perfect-perception track's BEV encoder (`--input oracle-bev`): past occupancy + drivable area -> F0.

It isolates prediction from perception: the input is the ground-truth occupancy of the T_in past frames (the
dataset already aligns them to the present frame) and the drivable area, so only the motion has to be learned.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from fiptr.model.encoder.backbone import BasicBlock, conv_bn_relu


class OracleBEVEncoder(nn.Module):
    """A small residual CNN over T_in + 1 binary BEV channels, with a 1/2 and 1/4 path for a wide receptive field.

    A vehicle moves ~20 cells in the 2 s of the future at 1 m cells; the stride-2 and dilated blocks give a
    receptive field of about 80 cells at full-resolution output, while the full-resolution skip keeps the
    one-cell detail of the occupancy.

    Args:
        embed_dim: channels of F0.
        past_frames: T_in.
        width: channels at full resolution (twice this at 1/2 and 1/4); embed_dim // 2 when None.
    """

    def __init__(self, *, embed_dim: int, past_frames: int, width: int | None = None) -> None:
        super().__init__()
        self.past_frames = past_frames
        c = width or max(embed_dim // 2, 8)
        self.stem = nn.Sequential(conv_bn_relu(past_frames + 1, c), BasicBlock(c, c))  # (H)
        self.down1 = nn.Sequential(BasicBlock(c, 2 * c, stride=2), BasicBlock(2 * c, 2 * c, dilation=2))  # (H/2)
        self.down2 = nn.Sequential(BasicBlock(2 * c, 2 * c, stride=2), BasicBlock(2 * c, 2 * c, dilation=2))  # (H/4)
        self.up1 = conv_bn_relu(4 * c, 2 * c)
        self.up0 = conv_bn_relu(2 * c + c, c)
        self.out = nn.Conv2d(c, embed_dim, 1)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Reads batch "past_instance" [B, T_in, H, W] (ids, 0 = background) and "drivable" [B, H, W].

        Returns "bev": F0 [B, embed_dim, H, W] in the present ego frame.
        """
        past = batch["past_instance"]
        if past.shape[1] != self.past_frames:
            raise ValueError(f"OracleBEVEncoder was built for {self.past_frames} past frames, got {past.shape[1]}")
        dtype = self.out.weight.dtype
        x = torch.cat([(past > 0).to(dtype), batch["drivable"][:, None].to(dtype)], dim=1)  # (B, T_in + 1, H, W)
        x0 = self.stem(x)  # (B, c, H, W)
        x1 = self.down1(x0)  # (B, 2c, H/2, W/2)
        x2 = self.down2(x1)  # (B, 2c, H/4, W/4)
        # Resize to the skip's size (not x2): odd sides such as 25 do not halve exactly.
        y = self.up1(torch.cat([x1, F.interpolate(x2, size=x1.shape[-2:], mode="bilinear", align_corners=False)], 1))
        y = self.up0(torch.cat([x0, F.interpolate(y, size=x0.shape[-2:], mode="bilinear", align_corners=False)], 1))
        return {"bev": self.out(y)}  # (B, embed_dim, H, W)
