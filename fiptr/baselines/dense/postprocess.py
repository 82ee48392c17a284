"""The dense baseline's post-processing (FIERY's `predict_instance_segmentation_and_trajectories`, with the
dataset's backward flow): what FipTR does without.

Per frame: foreground = sigmoid(seg) > 0.5; centres = local maxima of centerness above a threshold (max-pool
NMS), at most max_centres in raster order; each foreground cell joins the centre nearest to cell + offset.
Across frames: each instance of frame t is moved back to frame t-1 by the mean of cell + backward flow over its
cells; a Hungarian match of those points with the centres of frame t-1's instances gives it the old id when
closer than match_distance_cells, else a new one. (FIERY copies a frame's raw ids when the previous frame is
empty, so they can collide with earlier ids; here an unmatched instance always gets a fresh id.)
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment
from torch import Tensor

from fiptr.config import DenseConfig


def find_centres(centerness: Tensor, *, threshold: float, kernel: int, max_centres: int) -> Tensor:
    """centerness [H, W] -> centres [K, 2] (x, y) cells: cells equal to their kernel x kernel maximum and above
    `threshold`, the first max_centres in raster order."""
    heat = torch.where(centerness > threshold, centerness, torch.full_like(centerness, -1.0))
    pooled = F.max_pool2d(heat[None, None], kernel, stride=1, padding=kernel // 2)[0, 0]
    rows, cols = torch.nonzero((heat == pooled) & (heat > 0), as_tuple=True)
    return torch.stack([cols, rows], dim=-1).float()[:max_centres]


def group_cells(foreground: Tensor, offset: Tensor, centres: Tensor) -> Tensor:
    """foreground [H, W] bool, offset [2, H, W] (dx, dy), centres [K, 2] -> ids [H, W] int64: 1 + the index of
    the centre nearest to cell + offset on foreground cells, 0 elsewhere (all 0 without centres), made
    consecutive (ids of centres that gather no cell are dropped)."""
    H, W = foreground.shape
    ids = torch.zeros(H, W, dtype=torch.int64, device=foreground.device)
    if len(centres) == 0 or not foreground.any():
        return ids
    rows, cols = torch.nonzero(foreground, as_tuple=True)
    target = torch.stack([cols + offset[0, rows, cols], rows + offset[1, rows, cols]], dim=-1).float()  # (P, 2)
    nearest = torch.cdist(target, centres.to(target)).argmin(-1)  # (P,)
    _, consecutive = torch.unique(nearest, return_inverse=True)
    ids[rows, cols] = consecutive + 1
    return ids


def _centres(ids: np.ndarray, labels: np.ndarray, offset: np.ndarray | None = None) -> np.ndarray:
    """Mean (x, y) over the cells of each label (of cell + offset where given): [len(labels), 2]."""
    out = np.zeros((len(labels), 2))
    for i, k in enumerate(labels):
        rows, cols = np.nonzero(ids == k)
        pts = np.stack([cols, rows], axis=-1).astype(np.float64)
        if offset is not None:
            pts += offset[:, rows, cols].T
        out[i] = pts.mean(0)
    return out


def associate_ids(previous: np.ndarray, current: np.ndarray, backward_flow: np.ndarray, *, max_distance: float,
                  next_id: int) -> tuple[np.ndarray, int]:  # fmt: skip
    """Give frame t's raw ids `current` [H, W] the ids of frame t-1's `previous` [H, W] (already consistent).

    backward_flow [2, H, W] maps a cell of frame t to its position at t-1. Returns the relabelled frame and the
    next unused id.
    """
    out = np.zeros_like(current)
    cur = np.unique(current[current > 0])
    prev = np.unique(previous[previous > 0])
    mapping: dict[int, int] = {}
    if len(cur) and len(prev):
        dist = np.linalg.norm(_centres(current, cur, backward_flow)[:, None] - _centres(previous, prev)[None], axis=-1)
        for i, j in zip(*linear_sum_assignment(dist)):
            if dist[i, j] < max_distance:
                mapping[int(cur[i])] = int(prev[j])
    for k in cur:
        if int(k) not in mapping:
            mapping[int(k)] = next_id
            next_id += 1
        out[current == k] = mapping[int(k)]
    return out, next_id


def dense_instances(seg_logits: Tensor, centerness: Tensor, offset: Tensor, flow: Tensor, cfg: DenseConfig) -> Tensor:
    """One sample: seg_logits, centerness [T, H, W], offset [T, 2, H, W], flow [T - 1, 2, H, W] (backward flow of
    t = 1..T-1) -> temporally consistent instance ids [T, H, W] int64."""
    frames = []
    next_id = 1
    flow_np = flow.float().cpu().numpy()
    for t in range(seg_logits.shape[0]):
        centres = find_centres(centerness[t].float(), threshold=cfg.centre_threshold, kernel=cfg.nms_kernel,
                               max_centres=cfg.max_centres)  # fmt: skip
        raw = group_cells(seg_logits[t] > 0, offset[t].float(), centres).cpu().numpy()
        if t == 0:
            frames.append(raw)
            next_id = int(raw.max()) + 1
        else:
            ids, next_id = associate_ids(frames[-1], raw, flow_np[t - 1], max_distance=cfg.match_distance_cells,
                                         next_id=next_id)  # fmt: skip
            frames.append(ids)
    return torch.from_numpy(np.stack(frames)).to(seg_logits.device)


@torch.no_grad()
def predict_dense_instances(out: dict[str, Tensor], cfg: DenseConfig) -> Tensor:
    """The dense model's outputs (batched; see DenseBaseline) -> instance ids [B, T, H, W] int64."""
    return torch.stack([
        dense_instances(out["seg_logits"][b], out["centerness"][b], out["offset"][b], out["pred_flow"][b], cfg)
        for b in range(out["seg_logits"].shape[0])
    ])  # fmt: skip
