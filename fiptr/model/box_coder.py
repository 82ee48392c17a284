"""The 10-d box code the decoder regresses, and its inverse.

code = (x, y, log l, log w, z, log h, sin yaw, cos yaw, vx, vy): the centre in metres in the present ego frame,
as the released code regresses it, so the L1 cost and loss weights (0.25 per metre) see position as strongly as
there; boxes are (x, y, z, l, w, h, yaw, vx, vy) in metres and m/s. The decoder's reference points are the centres
normalised over the BEV range, one range for the grid and the boxes (the released code mixed +-51.2 m boxes with a
+-50 m grid): `centre_to_metres` and `centre_to_unit` convert.
"""

from __future__ import annotations

import torch

CODE_SIZE = 10
MATCH_DIMS = 8  # the matching cost leaves out the velocity, as the released code does
CODE_WEIGHTS = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 0.2)

BEVRange = tuple[float, float, float, float]  # (x_min_m, x_max_m, y_min_m, y_max_m)


def encode_boxes(boxes: torch.Tensor) -> torch.Tensor:
    """[..., 9] boxes -> [..., 10] codes."""
    x, y, z, l, w, h, yaw, vx, vy = boxes.unbind(-1)
    return torch.stack(
        [x, y, l.clamp_min(1e-3).log(), w.clamp_min(1e-3).log(), z, h.clamp_min(1e-3).log(),
         yaw.sin(), yaw.cos(), vx, vy], dim=-1
    )  # fmt: skip


def decode_boxes(code: torch.Tensor) -> torch.Tensor:
    """[..., 10] codes -> [..., 9] boxes."""
    x, y, ll, lw, z, lh, s, c, vx, vy = code.unbind(-1)
    return torch.stack([x, y, z, ll.exp(), lw.exp(), lh.exp(), torch.atan2(s, c), vx, vy], dim=-1)


def centre_to_metres(unit: torch.Tensor, bev_range: BEVRange) -> torch.Tensor:
    """[..., 2] (x, y) normalised to [0, 1] over the BEV range -> metres."""
    x_min, x_max, y_min, y_max = bev_range
    lo = unit.new_tensor([x_min, y_min])
    return lo + unit * unit.new_tensor([x_max - x_min, y_max - y_min])


def centre_to_unit(metres: torch.Tensor, bev_range: BEVRange) -> torch.Tensor:
    """The inverse of `centre_to_metres`."""
    x_min, x_max, y_min, y_max = bev_range
    return (metres - metres.new_tensor([x_min, y_min])) / metres.new_tensor([x_max - x_min, y_max - y_min])
