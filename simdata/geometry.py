"""Frames, poses, boxes and the BEV grid: the one place that owns every coordinate convention.

World: highway-env's plane made right-handed (X = x, Y = -y, yaw = -heading), z up, metres.
Ego: x forward, y left, z up, origin at the ego's centre on the ground.
Boxes are rows of BOX_FIELDS; yaw is the heading of the box's x (length) axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simdata.config import GridConfig

BOX_FIELDS = ("x", "y", "z", "l", "w", "h", "yaw", "vx", "vy")
X, Y, Z, L, W, H, YAW, VX, VY = range(9)


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def from_highway(x: float, y: float, heading: float) -> tuple[float, float, float]:
    """highway-env (screen, y down) position and heading -> right-handed world (x, y, yaw)."""
    return float(x), -float(y), float(wrap_angle(-heading))


def pose_matrix(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """A [4, 4] rigid transform rotating by yaw about z and translating to (x, y, z)."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = (x, y, z)
    return T


def yaw_of(T: np.ndarray) -> np.ndarray:
    """Yaw of [..., 4, 4] transforms (rotation about z only)."""
    return np.arctan2(T[..., 1, 0], T[..., 0, 0])


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of [..., 4, 4] rigid transforms."""
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a [4, 4] transform to [..., 2] (z = 0) or [..., 3] points."""
    pts = np.asarray(pts, dtype=np.float64)
    if pts.shape[-1] == 2:
        return pts @ T[:2, :2].T + T[:2, 3]
    return pts @ T[:3, :3].T + T[:3, 3]


def transform_boxes(T: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Express [N, 9] boxes given in frame A in frame B, where T maps A -> B (planar: yaw-only T).

    Positions are moved, yaw shifted, and velocity vectors rotated (not translated).
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    out = boxes.copy()
    if len(boxes) == 0:
        return out
    out[:, [X, Y]] = transform_points(T, boxes[:, [X, Y]])
    out[:, Z] = boxes[:, Z] + T[2, 3]
    out[:, YAW] = wrap_angle(boxes[:, YAW] + yaw_of(T))
    out[:, [VX, VY]] = boxes[:, [VX, VY]] @ T[:2, :2].T
    return out


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """Footprint corners [N, 4, 2] of [N, >=7] boxes, counter-clockwise (z up).

    Order: front-left, rear-left, rear-right, front-right (x forward, y left in the box frame).
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    half = np.stack([boxes[:, L], boxes[:, W]], axis=-1) / 2.0  # (N, 2)
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)  # (4, 2)
    local = signs[None] * half[:, None]  # (N, 4, 2)
    c, s = np.cos(boxes[:, YAW]), np.sin(boxes[:, YAW])
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (N, 2, 2)
    return np.einsum("nij,nkj->nki", R, local) + boxes[:, None, [X, Y]]


@dataclass(frozen=True)
class BEVGrid:
    """World <-> cell conversions of the BEV grid. Arrays are [..., H, W], rows along y, columns along x.

    Cell (row, col) has its centre at x = x_min + (col + 0.5) res, y = y_min + (row + 0.5) res.
    """

    x_min_m: float
    x_max_m: float
    y_min_m: float
    y_max_m: float
    resolution_m: float

    @classmethod
    def from_config(cls, cfg: GridConfig) -> BEVGrid:
        return cls(cfg.x_min_m, cfg.x_max_m, cfg.y_min_m, cfg.y_max_m, cfg.resolution_m)

    @property
    def H(self) -> int:
        return int(round((self.y_max_m - self.y_min_m) / self.resolution_m))

    @property
    def W(self) -> int:
        return int(round((self.x_max_m - self.x_min_m) / self.resolution_m))

    def ego_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """Continuous (col, row) coordinates of [..., 2] ego (x, y); cell centres land on integers."""
        xy = np.asarray(xy, dtype=np.float64)
        col = (xy[..., 0] - self.x_min_m) / self.resolution_m - 0.5
        row = (xy[..., 1] - self.y_min_m) / self.resolution_m - 0.5
        return np.stack([col, row], axis=-1)

    def cell_to_ego(self, colrow: np.ndarray) -> np.ndarray:
        """Ego (x, y) of [..., 2] continuous (col, row) coordinates."""
        colrow = np.asarray(colrow, dtype=np.float64)
        x = self.x_min_m + (colrow[..., 0] + 0.5) * self.resolution_m
        y = self.y_min_m + (colrow[..., 1] + 0.5) * self.resolution_m
        return np.stack([x, y], axis=-1)

    def cell_centres(self) -> np.ndarray:
        """Ego (x, y) of every cell centre, [H, W, 2]."""
        rows, cols = np.mgrid[0 : self.H, 0 : self.W]
        return self.cell_to_ego(np.stack([cols, rows], axis=-1))

    def centred_slices(self, extent_m: float) -> tuple[slice, slice]:
        """(row, col) slices of the central extent_m x extent_m square around the ego (x, y in [-e/2, e/2))."""
        lo_col = (-extent_m / 2 - self.x_min_m) / self.resolution_m
        lo_row = (-extent_m / 2 - self.y_min_m) / self.resolution_m
        n = extent_m / self.resolution_m
        for v in (lo_col, lo_row, n):
            if abs(v - round(v)) > 1e-6:
                raise ValueError(f"range {extent_m} m is not a whole number of {self.resolution_m} m cells")
        c0, r0, k = int(round(lo_col)), int(round(lo_row)), int(round(n))
        if c0 < 0 or r0 < 0 or c0 + k > self.W or r0 + k > self.H:
            raise ValueError(f"range {extent_m} m exceeds the grid")
        return slice(r0, r0 + k), slice(c0, c0 + k)
