"""Reference predictors that need no learning: the floor of the benchmark and a check of labels and metrics.

All read the present frame's ground truth, so they score 1.0 at t = 0 and only the future is predicted:
`static` copies the present instance map to every future frame; `constant-velocity` moves each present
box along its velocity (yaw fixed) and rasterises it with the labels' own rasteriser; `occupancy-velocity`
sees only what the oracle-bev track's models see, the past occupancy (with its ids), and moves each present
footprint along the velocity of its centroid over the past frames. The gap between the last two is what
measuring velocity on a 1 m grid over 1 s costs; a learned model on oracle-bev has that input too.
"""

from __future__ import annotations

from typing import Any, Literal, Protocol, get_args

import numpy as np

from simdata.geometry import VX, VY, BEVGrid, X, Y
from simdata.labels import rasterise_instances

ReferenceName = Literal["static", "constant-velocity", "occupancy-velocity"]
REFERENCE_PREDICTORS: tuple[str, ...] = get_args(ReferenceName)
# what each one reads, a suite table's "track" column: occupancy-velocity sees the oracle-bev models' input
REFERENCE_TRACKS: dict[ReferenceName, str] = {
    "static": "true present",
    "constant-velocity": "true present",
    "occupancy-velocity": "oracle-bev",
}


class Predictor(Protocol):
    def __call__(self, sample: dict[str, Any]) -> np.ndarray:
        """Instance ids [T_out + 1, H, W] int64 for t = 0..T_out of one (unbatched) sample."""
        ...


def _np(x: Any) -> np.ndarray:
    return x.numpy() if hasattr(x, "numpy") else np.asarray(x)


class StaticPredictor:
    """Everything stays where it is at t = 0."""

    def __call__(self, sample: dict[str, Any]) -> np.ndarray:
        instance = _np(sample["instance"])  # (T_out + 1, H, W)
        return np.repeat(instance[:1], len(instance), axis=0)


class ConstantVelocityPredictor:
    """Present boxes moved by velocity x (t * dt_s), rasterised on the grid."""

    def __init__(self, *, grid: BEVGrid, dt_s: float) -> None:
        self.grid, self.dt_s = grid, dt_s

    def __call__(self, sample: dict[str, Any]) -> np.ndarray:
        boxes = _np(sample["boxes"]).astype(np.float64)  # (N, 9), present ego frame
        ids = _np(sample["instance_ids"])
        T = _np(sample["instance"]).shape[0]
        out = np.zeros((T, self.grid.H, self.grid.W), dtype=np.int64)
        for t in range(T):
            moved = boxes.copy()
            moved[:, X] += boxes[:, VX] * t * self.dt_s
            moved[:, Y] += boxes[:, VY] * t * self.dt_s
            out[t] = rasterise_instances(self.grid, moved, ids)
        return out


class OccupancyVelocityPredictor:
    """Each present footprint shifted by t times its centroid's velocity, rounded to whole cells. The velocity, in
    cells per frame, is the least-squares line through the centroids of the past frames that show the instance
    (standing still when only t = 0 does).

    It reads "past_instance" [T_in, H, W] (t = -T_in + 1 .. 0, the ids of the future frames), and "instance" only
    for the horizon's length. A footprint cut by the grid's edge biases its centroid, as it would a model's view.
    """

    def __call__(self, sample: dict[str, Any]) -> np.ndarray:
        past = _np(sample["past_instance"])  # (T_in, H, W)
        T_in, H, W = past.shape
        T = _np(sample["instance"]).shape[0]
        out = np.zeros((T, H, W), dtype=np.int64)
        out[0] = past[-1]
        for i in np.unique(past[-1][past[-1] > 0]):
            masks = past == i  # (T_in, H, W)
            rows, cols = np.nonzero(masks[-1])
            seen = [k for k in range(T_in) if masks[k].any()]
            velocity = np.zeros(2)
            if len(seen) > 1:
                centres = np.stack([np.argwhere(masks[k]).mean(axis=0) for k in seen])  # (S, 2): row, col
                # the slope in closed form, not np.polyfit's LAPACK: a velocity of exactly k + 0.5 cells must
                # round the same on every machine (t = -2, -1, 0 gives (c_0 - c_-2) / 2)
                dt = np.array(seen, dtype=np.float64) - np.mean(seen)
                velocity = (dt[:, None] * centres).sum(axis=0) / (dt**2).sum()  # sum(dt) = 0: no mean to subtract
            for t in range(1, T):
                dr, dc = np.floor(velocity * t + 0.5).astype(np.int64)  # round half up: the same for every cell
                r, c = rows + dr, cols + dc
                keep = (r >= 0) & (r < H) & (c >= 0) & (c < W)
                out[t, r[keep], c[keep]] = i
        return out


def build_reference_predictor(name: str, *, grid: BEVGrid, dt_s: float) -> Predictor:
    if name == "static":
        return StaticPredictor()
    if name == "constant-velocity":
        return ConstantVelocityPredictor(grid=grid, dt_s=dt_s)
    if name == "occupancy-velocity":
        return OccupancyVelocityPredictor()
    raise ValueError(f"unknown predictor {name!r}; known: {', '.join(REFERENCE_PREDICTORS)}")
