"""BEV labels rasterised exactly from boxes, poses and road quads: instance maps, backward flow, drivable area.

A cell belongs to a box when the cell's centre lies inside the box footprint (closed boundary). Where boxes
overlap (a crash), the box drawn last wins; boxes are drawn in the order given.
"""

from __future__ import annotations

import cv2
import numpy as np

from simdata.geometry import YAW, BEVGrid, L, W, X, Y, box_corners, transform_points


def rasterise_instances(grid: BEVGrid, boxes: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Instance map [H, W] int64 (0 = background) of [N, 9] boxes in the grid's frame; NaN rows are skipped.

    Vectorised over boxes: each box tests the cells of its bounding rectangle, padded to the largest one.
    """
    out = np.zeros((grid.H, grid.W), dtype=np.int64)
    keep = ~np.isnan(np.asarray(boxes, dtype=np.float64)[:, 0]) if len(boxes) else np.zeros(0, bool)
    boxes, ids = np.asarray(boxes, dtype=np.float64)[keep], np.asarray(ids)[keep]
    if len(boxes) == 0:
        return out
    corners = grid.ego_to_cell(box_corners(boxes))  # (N, 4, 2) continuous (col, row)
    lo = np.floor(corners.min(axis=1)).astype(np.int64)  # (N, 2)
    hi = np.ceil(corners.max(axis=1)).astype(np.int64)
    kc, kr = (hi - lo + 1).max(axis=0)
    cols = lo[:, 0, None, None] + np.arange(kc)[None, None, :]  # (N, 1, kc)
    rows = lo[:, 1, None, None] + np.arange(kr)[None, :, None]  # (N, kr, 1)
    x = grid.x_min_m + (cols + 0.5) * grid.resolution_m - boxes[:, X, None, None]
    y = grid.y_min_m + (rows + 0.5) * grid.resolution_m - boxes[:, Y, None, None]
    c, s = np.cos(boxes[:, YAW])[:, None, None], np.sin(boxes[:, YAW])[:, None, None]
    eps = 1e-9  # centres exactly on an edge count as inside, independent of float noise in the rotation
    inside = np.abs(x * c + y * s) <= boxes[:, L, None, None] / 2 + eps
    inside &= np.abs(-x * s + y * c) <= boxes[:, W, None, None] / 2 + eps
    inside &= (cols >= 0) & (cols < grid.W) & (rows >= 0) & (rows < grid.H)  # (N, kr, kc)
    n, r, q = np.nonzero(inside)
    rr, cc = rows[n, r, 0], cols[n, 0, q]
    # Where boxes overlap the one drawn last wins: keep the largest box index per cell (ufunc.at is ordered).
    winner = np.zeros((grid.H, grid.W), dtype=np.int64)
    np.maximum.at(winner, (rr, cc), n + 1)
    fg = winner > 0
    out[fg] = ids[winner[fg] - 1]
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
    keep = (hi[:, 0] > -margin) & (hi[:, 1] > -margin) & (lo[:, 0] < grid.W + margin) & (lo[:, 1] < grid.H + margin)
    shift = 4  # sub-cell precision for the polygon edges
    pts = np.round(cells[keep] * (1 << shift)).astype(np.int32)
    for quad in pts:
        # one call per quad: fillPoly with many polygons would apply the even-odd rule to overlapping lanes
        cv2.fillConvexPoly(canvas, quad, 1, lineType=cv2.LINE_8, shift=shift)
    return canvas.astype(bool)
