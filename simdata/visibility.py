"""How much of a vehicle the cameras show, as a fraction: what nuScenes' visibility levels bin (0-40 % is
level 1, which FIERY and PowerBEV drop). The renderer counts the pixels each camera shows of a box; the fraction
puts them over the area the box would cover unoccluded."""

from __future__ import annotations

import cv2
import numpy as np

from simdata.cameras import CameraRig
from simdata.geometry import box_corners


def visible_fraction(rig: CameraRig, boxes_ego: np.ndarray, visible_px: np.ndarray) -> np.ndarray:
    """[N] estimate of how much of each box the cameras show: the most pixels any camera shows of it over the
    largest area any camera would show of it unoccluded (the hull of its projected corners, clipped to the
    image). Corners behind a camera are left out of that camera's hull; the fraction is capped at 1."""
    n = len(boxes_ego)
    if n == 0:
        return np.zeros(0)
    foot = box_corners(boxes_ego)  # (N, 4, 2)
    bottom = boxes_ego[:, 2] - boxes_ego[:, 5] / 2
    corners = np.concatenate(
        [np.concatenate([foot, np.repeat(z[:, None, None], 4, 1)], -1) for z in (bottom, bottom + boxes_ego[:, 5])], 1
    )  # (N, 8, 3)
    uv, depth, _ = rig.project(corners.reshape(-1, 3))
    uv, depth = uv.reshape(len(rig.K), n, 8, 2), depth.reshape(len(rig.K), n, 8)
    image = np.array([[0, 0], [rig.width_px, 0], [rig.width_px, rig.height_px], [0, rig.height_px]], np.float32)
    area = np.zeros(n)
    for c in range(len(rig.K)):
        for i in range(n):
            front = depth[c, i] > 0.1
            if front.sum() < 3:
                continue
            hull = cv2.convexHull(uv[c, i][front].astype(np.float32))
            clipped, _ = cv2.intersectConvexConvex(hull, image)
            area[i] = max(area[i], clipped)
    return np.where(area > 0, np.minimum(visible_px / np.maximum(area, 1.0), 1.0), 0.0)


LEVEL_BOUNDS = (0.4, 0.6, 0.8)  # nuScenes' visibility levels 1..4: 0-40 %, 40-60 %, 60-80 %, 80-100 %


def visibility_level(fraction: np.ndarray) -> np.ndarray:
    """nuScenes' visibility level (1..4) of each visible fraction in [0, 1]; the bins are closed on the right."""
    return np.searchsorted(np.array(LEVEL_BOUNDS), np.asarray(fraction, dtype=np.float64), side="left") + 1
