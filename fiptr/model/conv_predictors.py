"""The convolutional future predictors the paper compares FADA with (Table 2), and the dense baseline's:
a CNN that predicts every future frame at once (PowerBEV's kind) and a convolutional GRU rolled out one step
at a time (FIERY's and BEVerse's kind). Both keep FlowAwareBEVPredictor's interface, so either can replace it
in FipTR or feed the dense baseline's heads.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fiptr.model.predictor import ResidualConvBlock


class CNNFuturePredictor(nn.Module):
    """F_0 (B, C, H, W) -> F_1..F_T_out in parallel, from a two-scale residual CNN (an encoder-decoder with a skip,
    as PowerBEV's multi-scale predictor), and the backward flow of each step from the same trunk.

    Returns the FlowAwareBEVPredictor dict: features (B, T_out + 1, C, H, W) with F_0 first, flow (B, T_out, 2, H, W)
    in cells, channels (dx, dy).
    """

    def __init__(self, *, embed_dim: int, future_frames: int) -> None:
        super().__init__()
        C, self.future_frames = embed_dim, future_frames
        self.block_in = ResidualConvBlock(C, C, mid_channels=C)
        self.down = nn.Sequential(nn.Conv2d(C, 2 * C, 3, stride=2, padding=1), nn.ReLU(inplace=True))
        self.block_low = ResidualConvBlock(2 * C, 2 * C, mid_channels=2 * C)
        self.up = nn.Conv2d(2 * C, C, 1)
        self.block_out = ResidualConvBlock(C, C, mid_channels=C)
        self.to_features = nn.Conv2d(C, future_frames * C, 1)
        self.to_flow = nn.Conv2d(C, future_frames * 2, 3, padding=1)

    def forward(self, f0: Tensor) -> dict[str, Tensor]:
        B, C, H, W = f0.shape
        x = self.block_in(f0)
        low = self.block_low(self.down(x))
        x = self.block_out(x + F.interpolate(self.up(low), size=(H, W), mode="bilinear", align_corners=False))
        futures = self.to_features(x).view(B, self.future_frames, C, H, W)
        flow = self.to_flow(x).view(B, self.future_frames, 2, H, W)
        return {"features": torch.cat([f0[:, None], futures], dim=1), "flow": flow}


class ConvGRUCell(nn.Module):
    """A convolutional GRU: h' = (1 - z) h + z tanh(W_h [x, r h]), with gates z, r = sigmoid(W [x, h])."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.gates = nn.Conv2d(2 * channels, 2 * channels, 3, padding=1)
        self.candidate = nn.Conv2d(2 * channels, channels, 3, padding=1)

    def forward(self, x: Tensor, h: Tensor) -> Tensor:
        z, r = torch.sigmoid(self.gates(torch.cat([x, h], dim=1))).chunk(2, dim=1)
        return (1 - z) * h + z * torch.tanh(self.candidate(torch.cat([x, r * h], dim=1)))


class RNNFuturePredictor(nn.Module):
    """F_0 -> F_1..F_T_out recurrently: h_t = GRU(F_{t-1}, h_{t-1}) with h_0 = F_0, F_t = ResBlock(h_t), and
    flow_t from F_t by one flow head for every step (the recurrence shares its weights over time by nature).

    Returns the FlowAwareBEVPredictor dict (see CNNFuturePredictor).
    """

    def __init__(self, *, embed_dim: int, future_frames: int) -> None:
        super().__init__()
        C, self.future_frames = embed_dim, future_frames
        self.cell = ConvGRUCell(C)
        self.block = ResidualConvBlock(C, C, mid_channels=C)
        self.to_flow = nn.Conv2d(C, 2, 3, padding=1)

    def forward(self, f0: Tensor) -> dict[str, Tensor]:
        features, flows = [f0], []
        h = prev = f0
        for _ in range(self.future_frames):
            h = self.cell(prev, h)
            prev = self.block(h)
            features.append(prev)
            flows.append(self.to_flow(prev))
        return {"features": torch.stack(features, dim=1), "flow": torch.stack(flows, dim=1)}
