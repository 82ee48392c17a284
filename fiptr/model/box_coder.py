"""The 10-d box code the decoder regresses, and its inverse.

code = (cx, cy, log l, log w, z, log h, sin yaw, cos yaw, vx, vy) with (cx, cy) the box centre normalised to
[0, 1] over the BEV range (so it is the decoder's reference point); boxes are (x, y, z, l, w, h, yaw, vx, vy)
in the present ego frame, metres and m/s. One range for the grid and the boxes (the released code mixed
+-51.2 m boxes with a +-50 m grid).
"""

from __future__ import annotations

import torch

from simdata.geometry import BEVGrid

CODE_SIZE = 10
MATCH_DIMS = 8  # the matching cost leaves out the velocity, as the released code does
CODE_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)


def encode_boxes(boxes: torch.Tensor, grid: BEVGrid) -> torch.Tensor:
    """[..., 9] boxes -> [..., 10] codes."""
    x, y, z, l, w, h, yaw, vx, vy = boxes.unbind(-1)
    cx = (x - grid.x_min_m) / (grid.x_max_m - grid.x_min_m)
    cy = (y - grid.y_min_m) / (grid.y_max_m - grid.y_min_m)
    return torch.stack(
        [cx, cy, l.clamp_min(1e-3).log(), w.clamp_min(1e-3).log(), z, h.clamp_min(1e-3).log(),
         yaw.sin(), yaw.cos(), vx, vy], dim=-1
    )  # fmt: skip


def decode_boxes(code: torch.Tensor, grid: BEVGrid) -> torch.Tensor:
    """[..., 10] codes -> [..., 9] boxes."""
    cx, cy, ll, lw, z, lh, s, c, vx, vy = code.unbind(-1)
    x = grid.x_min_m + cx * (grid.x_max_m - grid.x_min_m)
    y = grid.y_min_m + cy * (grid.y_max_m - grid.y_min_m)
    return torch.stack([x, y, z, ll.exp(), lw.exp(), lh.exp(), torch.atan2(s, c), vx, vy], dim=-1)
