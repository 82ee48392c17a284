"""The renderer: composes ground/sky and vehicles into the six camera images, with depth and instance ids."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simdata.cameras import CameraRig
from simdata.config import CLASSES
from simdata.geometry import L, W, invert_pose, transform_boxes
from simdata.render.appearance import Appearance
from simdata.render.ground import GroundLayer, TextureSpec
from simdata.render.vehicles import VehiclePainter
from simdata.scene import RoadGeometry


@dataclass(frozen=True)
class RenderedFrame:
    """One frame of all six cameras, in the rig's (nuScenes) order.

    images: (6, 3, h, w) uint8 RGB. depth: (6, h, w) float32 camera z in metres, 0 on sky and where nothing
    lies within range. instance: (6, h, w) uint16 track id of the vehicle seen at each pixel, 0 elsewhere.
    """

    images: np.ndarray
    depth: np.ndarray
    instance: np.ndarray


class Renderer:
    """Renders frames for one camera rig; the per-pixel ray maps are computed once, here.

    max_range_m: the world fades into haze towards it and ends there (depth 0 beyond). The ground texture
    spans +-texture.half_m around the ego at texture.res_m per texel.
    """

    def __init__(self, rig: CameraRig, *, max_range_m: float = 70.0, texture: TextureSpec | None = None) -> None:
        self.rig = rig
        self.max_range_m = max_range_m
        self.ground = GroundLayer(rig, max_range_m=max_range_m, spec=texture or TextureSpec())
        self.vehicles = VehiclePainter(rig, max_range_m=max_range_m)
        n, h, w = len(rig.K), rig.height_px, rig.width_px
        rows, cols = np.mgrid[0 : n * h, 0:w]
        # Continuous pixel-centre coordinates of every stacked pixel, for the plane-depth gather.
        self._u = (cols + 0.5).reshape(-1).astype(np.float32)
        self._v = (rows % h + 0.5).reshape(-1).astype(np.float32)
        self._face_index = np.zeros((n * h, w), dtype=np.uint16)  # far more than the faces a frame draws

    def render(
        self,
        road: RoadGeometry,
        ego_pose: np.ndarray,
        boxes: np.ndarray,
        track_ids: np.ndarray,
        classes: np.ndarray,
        appearance: Appearance,
    ) -> RenderedFrame:
        """Render one frame. ego_pose (4, 4) ego -> world; boxes (N, 9) world; track_ids, classes (N,) int."""
        n, h, w = len(self.rig.K), self.rig.height_px, self.rig.width_px
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 9)
        track_ids = np.asarray(track_ids).reshape(-1)
        classes = np.asarray(classes).reshape(-1)
        if not len(boxes) == len(track_ids) == len(classes):
            raise ValueError(f"boxes, track_ids, classes disagree: {len(boxes)}, {len(track_ids)}, {len(classes)}")
        if len(track_ids) and (track_ids.min() < 1 or track_ids.max() > np.iinfo(np.uint16).max):
            raise ValueError("track ids must lie in [1, 65535] (0 is background in the uint16 instance image)")
        if len(classes) and (classes.min() < 0 or classes.max() >= len(CLASSES)):
            raise ValueError(f"classes must index {CLASSES}, got {sorted(set(classes.tolist()))}")
        boxes_ego = transform_boxes(invert_pose(ego_pose), boxes)
        # Whole vehicles beyond range are invisible in the haze: drop them before building faces.
        reach = np.hypot(boxes_ego[:, 0], boxes_ego[:, 1]) - np.hypot(boxes_ego[:, L], boxes_ego[:, W]) / 2
        keep = reach < self.max_range_m + 2.0
        boxes_ego, track_ids, classes = boxes_ego[keep], track_ids[keep], classes[keep]

        self.ground.paint_texture(road, ego_pose, boxes_ego, appearance)
        image = self.ground.compose(appearance)  # (6h, w, 3)
        light_ego = ego_pose[:3, :3].T @ appearance.light_unit
        face_index = self._face_index
        face_index.fill(0)
        planes, tracks = self.vehicles.paint(image, face_index, boxes_ego, classes, track_ids, appearance, light_ego)

        depth = self.ground.depth.copy().reshape(-1)
        instance = np.zeros(n * h * w, dtype=np.uint16)
        hit = np.flatnonzero(face_index != 0)  # via bool: several times faster than on uint16 directly
        if len(hit):
            k = face_index.reshape(-1)[hit]
            inv_z = planes[0][k] * self._u[hit] + planes[1][k] * self._v[hit] + planes[2][k]
            depth[hit] = np.clip(1.0 / np.maximum(inv_z, 1e-6), planes[3][k], planes[4][k])
            instance[hit] = tracks[k]
        images = np.ascontiguousarray(image.reshape(n, h, w, 3).transpose(0, 3, 1, 2))
        return RenderedFrame(images=images, depth=depth.reshape(n, h, w), instance=instance.reshape(n, h, w))
