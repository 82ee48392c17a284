"""Ground and sky of all six views: an ego-centred top-down texture painted per frame, one cv2.remap, fog.

With flat ground and a rigid rig, the ground point seen by every pixel is fixed in the ego frame, so the
ray -> ground -> texture maps, the ground depth and the fog weights are computed once per rig.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from simdata.cameras import CameraRig
from simdata.geometry import invert_pose, transform_points
from simdata.render.appearance import Appearance
from simdata.render.road import RoadLayout
from simdata.scene import RoadGeometry

_SHIFT = 4  # cv2 sub-pixel bits: coordinates are drawn in 1/16 px
_ONE = 1 << _SHIFT
_SIGN_X = np.array([1.0, -1.0, -1.0, 1.0])  # footprint corners: front-left, rear-left, rear-right, front-right
_SIGN_Y = np.array([1.0, 1.0, -1.0, -1.0])


@dataclass(frozen=True)
class TextureSpec:
    """The ego-centred texture: square of +-half_m at res_m per texel; rows along -x, columns along -y."""

    half_m: float = 72.0
    res_m: float = 0.2

    @property
    def size_px(self) -> int:
        return int(round(2 * self.half_m / self.res_m))

    def to_texel(self, xy_ego: np.ndarray) -> np.ndarray:
        """[..., 2] ego (x, y) -> [..., 2] (col, row) in cv2's convention (texel centres on integers)."""
        col = (self.half_m - xy_ego[..., 1]) / self.res_m - 0.5
        row = (self.half_m - xy_ego[..., 0]) / self.res_m - 0.5
        return np.stack([col, row], axis=-1)


class GroundLayer:
    """Precomputed per-pixel maps of one rig, and the per-frame texture painter and compositor.

    Pixel arrays are the six views stacked along rows: (6 h, w).
    depth: (6, h, w) float32 camera z of the ground point; 0 on sky and beyond max_range_m.
    """

    def __init__(self, rig: CameraRig, *, max_range_m: float, spec: TextureSpec) -> None:
        if max_range_m >= spec.half_m:
            raise ValueError(f"max_range_m ({max_range_m}) must lie inside the texture (+-{spec.half_m} m)")
        self.spec = spec
        self.max_range_m = max_range_m
        n, h, w = len(rig.K), rig.height_px, rig.width_px
        u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)  # pixel centres, as CameraRig.project
        pix = np.stack([u, v, np.ones_like(u)], axis=-1)  # (h, w, 3)
        # (6, h, w, 3) rays with camera z = 1, in camera then ego axes (matmul: einsum is slow here).
        ray_cam = (pix.reshape(1, -1, 3) @ np.linalg.inv(rig.K).transpose(0, 2, 1)).reshape(n, h, w, 3)
        ray_ego = (ray_cam.reshape(n, -1, 3) @ rig.cam2ego[:, :3, :3].transpose(0, 2, 1)).reshape(n, h, w, 3)
        origin = rig.cam2ego[:, None, None, :3, 3]  # (6, 1, 1, 3)
        down = ray_ego[..., 2] < -1e-9
        s = np.where(down, -origin[..., 2] / np.where(down, ray_ego[..., 2], -1.0), np.inf)  # camera z
        ground = origin + np.where(down, s, 0.0)[..., None] * ray_ego  # (6, h, w, 3)
        ground_range = np.hypot(ground[..., 0], ground[..., 1])
        on_ground = down & (ground_range < max_range_m)
        ray_len = np.linalg.norm(ray_cam, axis=-1)

        texel = spec.to_texel(ground[..., :2])
        texel[~on_ground] = -100.0  # outside the texture: the sample is replaced by haze anyway
        self.map1, self.map2 = cv2.convertMaps(
            texel[..., 0].reshape(n * h, w).astype(np.float32),
            texel[..., 1].reshape(n * h, w).astype(np.float32),
            cv2.CV_16SC2,
        )
        self.depth = np.where(on_ground, s, 0.0).astype(np.float32)
        self._dist = np.where(on_ground, s * ray_len, np.inf).reshape(n * h, w)
        self._range = np.where(on_ground, ground_range, np.inf).reshape(n * h, w)
        elevation = np.arcsin(np.clip(ray_ego[..., 2] / np.linalg.norm(ray_ego, axis=-1), -1, 1))
        # Sky gradient weight: horizon haze at elevation 0 to sky_rgb some 20 degrees up (haze below).
        self._sky_t = (np.clip(elevation / np.deg2rad(20.0), 0.0, 1.0) ** 0.7).reshape(n * h, w, 1)
        # Rows above the first one that sees ground within range are pure sky: they skip the remap.
        first = [int(np.argmax(on_ground[i].any(axis=1))) if on_ground[i].any() else h for i in range(n)]
        self._rows = [(i * h, i * h + f, (i + 1) * h) for i, f in enumerate(first)]  # (top, ground, end)
        size = spec.size_px
        self.texture = np.empty((size, size, 3), dtype=np.uint8)
        self._base = np.empty_like(self.texture)
        self._bg = np.empty((n * h, w, 3), dtype=np.uint8)
        self._cached: Appearance | None = None
        self._layout: RoadLayout | None = None
        self._keep = np.empty((n * h, w, 3), dtype=np.uint16)
        self._haze = np.empty((n * h, w, 3), dtype=np.uint16)
        self._sky = np.empty((n * h, w, 3), dtype=np.uint8)

    def _prepare(self, app: Appearance) -> None:
        """Per-appearance constants (once per episode): the filled texture and the fog/sky blend."""
        if self._cached == app:
            return
        self._base[:] = np.asarray(app.ground_rgb, dtype=np.uint8)
        weight = app.fog_weight(self._dist, self._range, self.max_range_m)  # (6h, w); 1 on sky
        hz, sky = np.asarray(app.horizon_rgb, np.float64), np.asarray(app.sky_rgb, np.float64)
        haze = hz + self._sky_t * (sky - hz)  # (6h, w, 3)
        # Fixed-point blend out = (bg * keep + haze) >> 8, with keep + weight summing to exactly 256.
        keep = np.round(256.0 * (1.0 - weight)).astype(np.uint16)
        self._keep[:] = keep[..., None]
        self._haze[:] = np.round(haze * (256 - keep[..., None])).astype(np.uint16)
        self._sky = np.round(haze).astype(np.uint8)
        self._cached = app

    def paint_texture(
        self, road: RoadGeometry, ego_pose: np.ndarray, boxes_ego: np.ndarray, app: Appearance
    ) -> np.ndarray:
        """Paint the (S, S, 3) top-down texture of this frame: ground, road, contact shadows, markings."""
        self._prepare(app)
        tex, spec = self.texture, self.spec
        np.copyto(tex, self._base)
        world_to_ego = invert_pose(ego_pose)
        if self._layout is None or not self._layout.built_from(road):
            self._layout = RoadLayout(road)  # once per episode: the road does not change
        outlines, marks_w = self._layout.near(ego_pose[:2, 3], spec.half_m * np.sqrt(2.0))
        if outlines:
            flat = self._fixed(spec.to_texel(transform_points(world_to_ego, np.concatenate(outlines))))
            asphalt = tuple(int(c) for c in app.asphalt_rgb)
            for poly in np.split(flat, np.cumsum([len(o) for o in outlines])[:-1]):
                cv2.fillPoly(tex, [poly], asphalt, cv2.LINE_8, _SHIFT)  # one polygon per call (even-odd)
        if len(boxes_ego):
            self._paint_shadows(boxes_ego)
        if len(marks_w):
            segs = self._fixed(spec.to_texel(transform_points(world_to_ego, marks_w)))  # (M, 2, 2)
            thickness = max(1, int(round(0.2 / spec.res_m)))
            cv2.polylines(
                tex, list(segs), False, tuple(int(c) for c in app.marking_rgb), thickness, cv2.LINE_AA, _SHIFT
            )
        return tex

    def _paint_shadows(self, boxes_ego: np.ndarray) -> None:
        """Soft contact shadows: two nested darkened footprints, darkening whatever lies under the centre.

        Written out with broadcasting, not via footprints()/to_texel(): at 25 boxes the many small
        numpy calls cost more than the drawing."""
        tex, spec = self.texture, self.spec
        x, y, yaw, l, w = (boxes_ego[:, i] for i in (0, 1, 6, 3, 4))
        col, row = (spec.half_m - y) / spec.res_m - 0.5, (spec.half_m - x) / spec.res_m - 0.5
        ci, ri = np.round(col).astype(np.int64), np.round(row).astype(np.int64)
        inside = (ci >= 0) & (ci < spec.size_px) & (ri >= 0) & (ri < spec.size_px)
        if not inside.any():
            return
        under = tex[ri[inside], ci[inside]].astype(np.float64)  # (n, 3): road or grass
        x, y, yaw, l, w = (a[inside] for a in (x, y, yaw, l, w))
        margins = np.array([0.45, 0.12])[:, None, None]  # (2, 1, 1): outer ring, inner ring
        lx = _SIGN_X * (l[None, :, None] / 2 + margins)  # (2, n, 4) footprint corners, box frame
        ly = _SIGN_Y * (w[None, :, None] / 2 + margins)
        c, s = np.cos(yaw)[None, :, None], np.sin(yaw)[None, :, None]
        ex, ey = c * lx - s * ly + x[None, :, None], s * lx + c * ly + y[None, :, None]  # ego
        pts = np.empty(ex.shape + (2,), dtype=np.int32)  # (2, n, 4, 2) texel (col, row), fixed point
        pts[..., 0] = np.round(((spec.half_m - ey) / spec.res_m - 0.5) * _ONE)
        pts[..., 1] = np.round(((spec.half_m - ex) / spec.res_m - 0.5) * _ONE)
        for ring, factor in zip(pts, (0.78, 0.55)):
            for poly, colour in zip(ring, (under * factor).astype(int).tolist()):
                cv2.fillConvexPoly(tex, poly, colour, cv2.LINE_AA, _SHIFT)

    @staticmethod
    def _fixed(texel: np.ndarray) -> np.ndarray:
        return np.round(texel * _ONE).astype(np.int32)

    def compose(self, app: Appearance) -> np.ndarray:
        """The (6 h, w, 3) uint8 background of all views from the painted texture: remap, then fog and sky."""
        self._prepare(app)
        out = self._bg
        for top, ground, end in self._rows:
            out[top:ground] = self._sky[top:ground]
            if ground == end:
                continue
            seg = out[ground:end]  # a row range of a C-contiguous image: contiguous, as cv2 needs
            cv2.remap(self.texture, self.map1[ground:end], self.map2[ground:end], cv2.INTER_LINEAR, dst=seg)
            mixed = seg * self._keep[ground:end]
            mixed += self._haze[ground:end]
            mixed >>= 8
            seg[:] = mixed
        return out
