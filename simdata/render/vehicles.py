"""Vehicles as shaded boxes in all six views: faces in the ego frame, culling, clipping, painter's drawing.

Alongside the colour, every drawn face writes its own index into a face-index image (no anti-aliasing)
and records its plane as 1/z = a u + b v + c, so depth and instance images need no per-pixel z-buffer.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from simdata.cameras import CameraRig
from simdata.geometry import YAW, H, L, W, X, Y, Z
from simdata.render.appearance import Appearance
from simdata.render.parts import BODY, CARGO, EMISSIVE, MATERIAL_RGB, TABLE, footprints

_SHIFT = 4  # cv2 sub-pixel bits
_ONE = 1 << _SHIFT
_CARGO_WHITE = np.array([226.0, 226.0, 220.0])  # trailers are mostly light: cargo = paint mixed with it


@dataclass(frozen=True)
class Faces:
    """F faces of N vehicles. verts (F, 4, 3) and normals (F, 3) in ego; vehicle, order (index in the
    template), part (F,) int; detail, emissive (F,) bool; rgb (F, 3) unshaded colour."""

    verts: np.ndarray
    normals: np.ndarray
    vehicle: np.ndarray
    order: np.ndarray
    part: np.ndarray
    detail: np.ndarray
    rgb: np.ndarray
    emissive: np.ndarray


def build_faces(boxes_ego: np.ndarray, classes: np.ndarray, paint_rgb: np.ndarray) -> Faces:
    """Place every vehicle's template faces: [N, 9] ego boxes, [N] classes, [N, 3] paint -> Faces."""
    cls = np.asarray(classes, dtype=np.int64)
    n, F = len(cls), TABLE.verts.shape[1]
    b = boxes_ego
    local = TABLE.verts[cls] * b[:, None, None, [L, W, H]]  # (N, F, 4, 3) metres, box frame
    c, s = np.cos(b[:, YAW])[:, None, None], np.sin(b[:, YAW])[:, None, None]  # (N, 1, 1)
    verts = np.empty_like(local)  # the yaw rotation written out: einsum is slow at these sizes
    verts[..., 0] = c * local[..., 0] - s * local[..., 1] + b[:, X, None, None]
    verts[..., 1] = s * local[..., 0] + c * local[..., 1] + b[:, Y, None, None]
    verts[..., 2] = local[..., 2] + (b[:, Z] - b[:, H] / 2)[:, None, None]  # heights from the box bottom
    local_n = TABLE.normals[cls]  # (N, F, 3)
    normals = np.empty_like(local_n)
    normals[..., 0] = c[..., 0] * local_n[..., 0] - s[..., 0] * local_n[..., 1]
    normals[..., 1] = s[..., 0] * local_n[..., 0] + c[..., 0] * local_n[..., 1]
    normals[..., 2] = local_n[..., 2]
    material = TABLE.material[cls]  # (N, F)
    paint = np.asarray(paint_rgb, dtype=np.float64)[:, None, :]  # (N, 1, 3)
    rgb = np.where((material == BODY)[..., None], paint, MATERIAL_RGB[material])
    rgb = np.where((material == CARGO)[..., None], (paint + _CARGO_WHITE) / 2, rgb)
    valid = TABLE.valid[cls].reshape(-1)
    return Faces(
        verts=verts.reshape(-1, 4, 3)[valid],
        normals=normals.reshape(-1, 3)[valid],
        vehicle=np.repeat(np.arange(n), F)[valid],
        order=np.tile(np.arange(F), n)[valid],
        part=TABLE.part[cls].reshape(-1)[valid],
        detail=TABLE.detail[cls].reshape(-1)[valid],
        rgb=rgb.reshape(-1, 3)[valid],
        emissive=EMISSIVE[material].reshape(-1)[valid],
    )


def clip_near(poly_cam: np.ndarray, near_m: float) -> list[list[float]]:
    """Sutherland-Hodgman clip of a [k, 3] camera-frame polygon to z >= near_m: k' vertices (k' may be 0).

    Plain Python floats: for one quad this is several times faster than numpy scalar arithmetic."""
    pts: list[list[float]] = poly_cam.tolist()
    out: list[list[float]] = []
    for i, a in enumerate(pts):
        b = pts[(i + 1) % len(pts)]
        a_in, b_in = a[2] >= near_m, b[2] >= near_m
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near_m - a[2]) / (b[2] - a[2])
            out.append([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), near_m])
    return out


def _corner_min(a: np.ndarray) -> np.ndarray:
    """Min over the 4 corners of (..., 4, 2), as pairwise minima: faster than a strided reduction."""
    return np.minimum(np.minimum(a[..., 0, :], a[..., 1, :]), np.minimum(a[..., 2, :], a[..., 3, :]))


def _corner_max(a: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(a[..., 0, :], a[..., 1, :]), np.maximum(a[..., 2, :], a[..., 3, :]))


class VehiclePainter:
    """Draws vehicles into stacked (6 h, w, 3) colour and (6 h, w) face-index images of one rig."""

    def __init__(self, rig: CameraRig, *, max_range_m: float, near_m: float = 0.15) -> None:
        E = rig.ego2cam
        self.R, self.t = E[:, :3, :3], E[:, :3, 3]  # ego -> camera
        self.K, self.K_inv = rig.K, np.linalg.inv(rig.K)
        self._K_rows: list[list[list[float]]] = rig.K.tolist()
        self.cam_pos = rig.cam2ego[:, :3, 3]  # (6, 3)
        self.h, self.w = rig.height_px, rig.width_px
        self.max_range_m, self.near_m = max_range_m, near_m

    def paint(
        self,
        image: np.ndarray,
        face_index: np.ndarray,
        boxes_ego: np.ndarray,
        classes: np.ndarray,
        track_ids: np.ndarray,
        app: Appearance,
        light_ego: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw far-to-near into image and face_index (entries 1..K, drawing order).

        Returns the plane table (5, K + 1) float32: rows a, b, c of 1/z = a u + b v + c (pixel centres
        at +0.5) and the face's z_min, z_max; and the track table (K + 1,) uint16. Entry 0 is background."""
        faces = build_faces(boxes_ego, classes, app.vehicle_colors(track_ids))
        dist = self._footprint_distance(boxes_ego)  # (6, N)
        cam_of, face_of = self._pairs(faces, boxes_ego, dist)  # (J,) each camera with each face it may see
        if len(face_of) >= np.iinfo(face_index.dtype).max:
            raise ValueError(f"{len(face_of)} vehicle faces overflow a {face_index.dtype} face-index image")
        # Per (camera, face) pair from here on, so the cost follows what the cameras actually see.
        cam = faces.verts[face_of] @ self.R[cam_of].transpose(0, 2, 1) + self.t[cam_of][:, None, :]  # (J, 4, 3)
        z = cam[..., 2]
        centre = (faces.verts[face_of, 0] + faces.verts[face_of, 2]) / 2  # (J, 3): faces are rectangles
        to_cam = self.cam_pos[cam_of] - centre
        in_front = z > self.near_m
        all_front = in_front.all(-1)
        uv = (cam @ self.K[cam_of].transpose(0, 2, 1))[..., :2] / np.maximum(z, self.near_m)[..., None]  # (J, 4, 2)
        lo, hi = _corner_min(uv), _corner_max(uv)  # (J, 2) projected bounding boxes (exact where all_front)
        on_image = (hi[:, 0] > 0) & (lo[:, 0] < self.w) & (hi[:, 1] > 0) & (lo[:, 1] < self.h)
        # Details under half a pixel wide or tall are dropped: invisible, and a draw call each.
        tiny = faces.detail[face_of] & ((hi - lo) < 0.5).any(-1) & all_front
        facing = (to_cam * faces.normals[face_of]).sum(-1) > 1e-6  # back-face culling
        keep = np.flatnonzero(facing & in_front.any(-1) & (on_image | ~all_front) & ~tiny)
        veh = faces.vehicle[face_of[keep]]
        part = faces.part[face_of[keep]]
        part = np.where(self._flipped(boxes_ego, classes)[cam_of[keep], veh], 1 - part, part)
        far_to_near = np.lexsort((faces.order[face_of[keep]], part, veh, -dist[cam_of[keep], veh], cam_of[keep]))
        sel = keep[far_to_near]
        cam_of, face_of, cam, uv, all_front, to_cam = (a[sel] for a in (cam_of, face_of, cam, uv, all_front, to_cam))

        colours = self._colours(faces, face_of, to_cam, centre[sel], app, light_ego)  # (J', 3) uint8
        normal_cam = (self.R[cam_of] @ faces.normals[face_of][:, :, None])[..., 0]  # (J', 3)
        offset = (normal_cam * cam[:, 0]).sum(-1)  # plane n . X = offset, < 0 where facing
        planes = (normal_cam[:, None, :] @ self.K_inv[cam_of])[:, 0] / np.minimum(offset, -1e-9)[:, None]
        pts = np.round((np.clip(uv, -1e6, 1e6) - 0.5) * _ONE).astype(np.int32)  # cv2: pixel centres on integers
        views = [image[n * self.h : (n + 1) * self.h] for n in range(len(self.K))]
        index_views = [face_index[n * self.h : (n + 1) * self.h] for n in range(len(self.K))]
        drawn: list[int] = []
        rows = zip(cam_of.tolist(), pts, colours.tolist(), faces.detail[face_of].tolist(), all_front.tolist())
        for j, (n, poly, colour, detail, whole) in enumerate(rows):
            if not whole:
                poly = self._clipped(n, cam[j])
                if len(poly) < 3:
                    continue
            cv2.fillConvexPoly(views[n], poly, colour, cv2.LINE_AA, _SHIFT)
            if not detail:  # details lie inside their face, whose plane and id they share
                drawn.append(j)
                cv2.fillConvexPoly(index_views[n], poly, len(drawn), cv2.LINE_8, _SHIFT)
        plane_table = np.zeros((5, len(drawn) + 1), dtype=np.float32)
        track_table = np.zeros(len(drawn) + 1, dtype=np.uint16)
        plane_table[:3, 1:] = planes[drawn].T
        # A face's depth range: edge pixels whose centres fall just off a face seen at a grazing angle
        # would extrapolate its plane far away; clamping keeps them within the face.
        z = np.clip(cam[drawn, :, 2], self.near_m, None)
        plane_table[3, 1:], plane_table[4, 1:] = z.min(axis=1), z.max(axis=1)
        track_table[1:] = np.asarray(track_ids)[faces.vehicle[face_of[drawn]]]
        return plane_table, track_table

    def _pairs(self, faces: Faces, boxes: np.ndarray, dist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(camera, face) index pairs [J] for every vehicle whose box may show in that camera.

        A box is kept where it is within range, partly in front of the camera and, if wholly in front,
        where its projected bounding box meets the image; its faces are then culled one by one."""
        n_cam, n_box = len(self.K), len(boxes)
        if not n_box:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        foot = footprints(boxes)  # (N, 4, 2)
        bottom = (boxes[:, Z] - boxes[:, H] / 2)[:, None, None].repeat(4, 1)
        corners = np.concatenate(
            [np.concatenate([foot, bottom], -1), np.concatenate([foot, bottom + boxes[:, H, None, None]], -1)], 1
        )  # (N, 8, 3)
        cam = corners.reshape(1, -1, 3) @ self.R.transpose(0, 2, 1) + self.t[:, None, :]  # (6, N * 8, 3)
        z = cam[..., 2].reshape(n_cam, n_box, 8)
        uv = (
            ((cam @ self.K.transpose(0, 2, 1))[..., :2]).reshape(n_cam, n_box, 8, 2)
            / np.maximum(z, self.near_m)[..., None]
        )
        lo, hi = uv.min(axis=2), uv.max(axis=2)
        on_image = (hi[..., 0] > 0) & (lo[..., 0] < self.w) & (hi[..., 1] > 0) & (lo[..., 1] < self.h)
        front = z > self.near_m
        visible = front.any(-1) & (on_image | ~front.all(-1)) & (dist <= self.max_range_m)  # (6, N)
        pair_cam, pair_box = np.nonzero(visible)
        count = np.bincount(faces.vehicle, minlength=n_box)
        start = np.cumsum(count) - count  # faces are grouped by vehicle, in vehicle order
        c = count[pair_box]
        face_of = np.repeat(start[pair_box] - (np.cumsum(c) - c), c) + np.arange(c.sum())
        return np.repeat(pair_cam, c), face_of

    def _clipped(self, n: int, poly_cam: np.ndarray) -> np.ndarray:
        """Near-plane clip, then project: [k, 2] int32 fixed-point pixel coordinates (k may be 0)."""
        (k00, k01, k02), (k10, k11, k12), _ = self._K_rows[n]
        lim = 1e6  # vertices on the near plane can project far outside: keep them in int32 range

        def fixed(a: float) -> int:
            return round(max(-lim, min(lim, a - 0.5)) * _ONE)

        uv = [
            (fixed((k00 * x + k01 * y + k02 * z) / z), fixed((k10 * x + k11 * y + k12 * z) / z))
            for x, y, z in clip_near(poly_cam, self.near_m)
        ]
        return np.array(uv, dtype=np.int32).reshape(-1, 2)

    def _footprint_distance(self, boxes: np.ndarray) -> np.ndarray:
        """(6, N) horizontal distance from each camera to the nearest point of each footprint.

        The painter's key: robust for a long truck beside a short car, where centre distances mislead."""
        local = self._camera_in_box(boxes)
        gap = np.maximum(np.abs(local[..., :2]) - boxes[None, :, [L, W]] / 2, 0.0)
        return np.hypot(gap[..., 0], gap[..., 1])

    def _camera_in_box(self, boxes: np.ndarray) -> np.ndarray:
        """(6, N, 3) camera positions in each box's frame (origin at the bottom centre, x forward)."""
        d = self.cam_pos[:, None, :] - np.stack([boxes[:, X], boxes[:, Y], boxes[:, Z] - boxes[:, H] / 2], -1)[None]
        c, s = np.cos(boxes[:, YAW]), np.sin(boxes[:, YAW])
        return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], axis=-1)

    def _flipped(self, boxes: np.ndarray, classes: np.ndarray) -> np.ndarray:
        """(6, N) True where the camera is on part 0's side of the split plane, so part 1 goes first.

        Two convex parts on either side of a plane: the one on the camera's side can hide the other,
        never the reverse, so it is drawn last (a car's cabin, seen from above its body; a truck's cab
        or its cargo box, whichever end the camera is at)."""
        cls = np.asarray(classes, dtype=np.int64)
        axis, frac = TABLE.split_axis[cls], TABLE.split_frac[cls]
        a = np.maximum(axis, 0)
        rows = np.arange(len(boxes))
        coord = self._camera_in_box(boxes)[:, rows, a]  # (6, N)
        return (axis >= 0)[None] & (coord <= (frac * boxes[:, [L, W, H]][rows, a])[None])

    def _colours(
        self,
        faces: Faces,
        face_of: np.ndarray,
        to_cam: np.ndarray,
        centre: np.ndarray,
        app: Appearance,
        light_ego: np.ndarray,
    ) -> np.ndarray:
        """(J, 3) uint8 colours of faces [J]: half-Lambert flat shading (lights unshaded), then fog by distance."""
        lam = (faces.normals[face_of] @ light_ego + 1.0) / 2.0
        shade = np.where(faces.emissive[face_of], 1.0, app.ambient + app.diffuse * lam * lam)
        lit = np.clip(faces.rgb[face_of] * shade[:, None], 0, 255)  # (J, 3)
        dist = np.sqrt((to_cam * to_cam).sum(-1))
        fog = app.fog_weight(dist, np.hypot(centre[:, 0], centre[:, 1]), self.max_range_m)
        horizon = np.asarray(app.horizon_rgb, dtype=np.float64)
        return np.round(lit + fog[:, None] * (horizon - lit)).astype(np.uint8)
