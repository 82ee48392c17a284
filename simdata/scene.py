"""What a simulated episode is, independent of highway-env: the road, and per keyframe the ego pose and boxes.

The simulator produces an EpisodeTrace, the renderer draws its frames, the shard stores it, and the labels
are rasterised from it. Everything is in the right-handed world frame (see simdata.geometry).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RoadGeometry:
    """Road surface and markings in the world frame.

    quads: [Q, 4, 2] float, convex quads whose union is the drivable area.
    markings: [M, 2, 2] float, painted line segments (a dashed line is one segment per dash).
    """

    quads: np.ndarray
    markings: np.ndarray

    def cropped(self, centres_xy: np.ndarray, radius_m: float) -> RoadGeometry:
        """Only the quads and markings within radius_m of any of the [P, 2] centres."""
        centres = np.asarray(centres_xy, dtype=np.float64).reshape(-1, 2)

        def near(points: np.ndarray) -> np.ndarray:  # points (K, V, 2) -> (K,) bool
            if len(points) == 0:
                return np.zeros(0, dtype=bool)
            lo, hi = points.min(axis=1), points.max(axis=1)  # (K, 2) bounding boxes
            d = np.maximum(0.0, np.maximum(lo[:, None] - centres[None], centres[None] - hi[:, None]))
            return (np.hypot(d[..., 0], d[..., 1]) <= radius_m).any(axis=1)

        return RoadGeometry(self.quads[near(self.quads)], self.markings[near(self.markings)])


@dataclass
class FrameState:
    """One keyframe. boxes: [N, 9] world-frame (x, y, z, l, w, h, yaw, vx, vy); track_ids, classes: [N] int."""

    ego_pose: np.ndarray  # (4, 4) ego -> world
    boxes: np.ndarray
    track_ids: np.ndarray
    classes: np.ndarray


@dataclass
class EpisodeTrace:
    """A whole simulated episode: the road, the keyframes and why it ended."""

    scenario: str
    seed: int
    road: RoadGeometry
    frames: list[FrameState]
    end_reason: str  # "length" | "ego_crashed" | "ego_offroad"

    def __len__(self) -> int:
        return len(self.frames)
