"""BEV labels rasterised exactly from boxes, poses and road quads: instance maps, backward flow, drivable area.

A cell belongs to a box when the cell's centre lies inside the box footprint (closed boundary). Where boxes
overlap (a crash), the box drawn last wins; boxes are drawn in the order given.
"""

from __future__ import annotations

import cv2
import numpy as np

from simdata.geometry import YAW, BEVGrid, box_corners, transform_points


def _cells_in_box(grid: BEVGrid, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the cells whose centres lie in one box's footprint; box is [>=7] in the grid's frame."""
    corners = grid.ego_to_cell(box_corners(box[None])[0])  # (4, 2) continuous (col, row)
    c0, r0 = np.floor(corners.min(axis=0)).astype(int)
    c1, r1 = np.ceil(corners.max(axis=0)).astype(int)
    c0, r0 = max(c0, 0), max(r0, 0)
    c1, r1 = min(c1, grid.W - 1), min(r1, grid.H - 1)
    if c1 < c0 or r1 < r0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    rows, cols = np.mgrid[r0 : r1 + 1, c0 : c1 + 1]
    xy = grid.cell_to_ego(np.stack([cols, rows], axis=-1)) - box[:2]  # (h, w, 2) relative to the centre
    c, s = np.cos(box[YAW]), np.sin(box[YAW])
    along = xy[..., 0] * c + xy[..., 1] * s
    across = -xy[..., 0] * s + xy[..., 1] * c
    eps = 1e-9  # centres exactly on an edge count as inside, independent of float noise in the rotation
    inside = (np.abs(along) <= box[3] / 2 + eps) & (np.abs(across) <= box[4] / 2 + eps)
    return rows[inside], cols[inside]


def rasterise_instances(grid: BEVGrid, boxes: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Instance map [H, W] int64 (0 = background) of [N, 9] boxes in the grid's frame; NaN rows are skipped."""
    out = np.zeros((grid.H, grid.W), dtype=np.int64)
    for box, inst in zip(boxes, ids):
        if np.isnan(box[0]):
            continue
        rows, cols = _cells_in_box(grid, box)
        out[rows, cols] = inst
    return out


def backward_flow(
    grid: BEVGrid, instance: np.ndarray, boxes_now: np.ndarray, boxes_prev: np.ndarray, ids: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Backward flow [2, H, W] float32 (dx, dy in cells) and its mask [H, W] bool at one frame.

    For a cell of instance k at this frame, the flow points to where the same point of k's box was one
    frame earlier (rigid motion of the box: p_prev = R_prev R_now^T (p - c_now) + c_prev). Both box sets are
    [N, 9] in the same (present ego) frame, row-aligned with `ids`; NaN rows are absent. The mask is True
    where the instance exists in both frames; elsewhere the flow is 0.
    """
    flow = np.zeros((2, grid.H, grid.W), dtype=np.float32)
    mask = np.zeros((grid.H, grid.W), dtype=bool)
    if len(ids) == 0:
        return flow, mask
    lut = np.full(int(max(ids.max(), instance.max())) + 1, -1, dtype=np.int64)
    lut[ids] = np.arange(len(ids))
    k = lut[instance]  # (H, W) row of each cell's box, -1 for background
    valid = (k >= 0) & ~np.isnan(boxes_prev[np.maximum(k, 0), 0]) & (instance > 0)
    if not valid.any():
        return flow, mask
    rows, cols = np.nonzero(valid)
    kk = k[rows, cols]
    p = grid.cell_to_ego(np.stack([cols, rows], axis=-1))  # (P, 2)
    now, prev = boxes_now[kk], boxes_prev[kk]
    d_yaw = prev[:, YAW] - now[:, YAW]
    c, s = np.cos(d_yaw), np.sin(d_yaw)
    rel = p - now[:, :2]
    p_prev = np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]], -1) + prev[:, :2]
    delta = (p_prev - p) / grid.resolution_m
    flow[0, rows, cols] = delta[:, 0]
    flow[1, rows, cols] = delta[:, 1]
    mask[rows, cols] = True
    return flow, mask


def rasterise_drivable(grid: BEVGrid, quads_world: np.ndarray, world_to_ego: np.ndarray) -> np.ndarray:
    """Drivable area [H, W] bool: the union of the [Q, 4, 2] world road quads, in the grid's frame."""
    canvas = np.zeros((grid.H, grid.W), dtype=np.uint8)
    if len(quads_world) == 0:
        return canvas.astype(bool)
    cells = grid.ego_to_cell(transform_points(world_to_ego, quads_world))  # (Q, 4, 2) (col, row)
    margin = 2.0
    lo, hi = cells.min(axis=1), cells.max(axis=1)
    keep = (
        (hi[:, 0] > -margin)
        & (hi[:, 1] > -margin)
        & (lo[:, 0] < grid.W + margin)
        & (lo[:, 1] < grid.H + margin)
    )
    shift = 4  # sub-cell precision for the polygon edges
    pts = np.round(cells[keep] * (1 << shift)).astype(np.int32)
    for quad in pts:
        # one call per quad: fillPoly with many polygons would apply the even-odd rule to overlapping lanes
        cv2.fillConvexPoly(canvas, quad, 1, lineType=cv2.LINE_8, shift=shift)
    return canvas.astype(bool)
