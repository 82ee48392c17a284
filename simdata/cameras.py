"""The surround camera rig: six nuScenes-ordered pinhole cameras on the ego, and projection into them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simdata.config import CameraConfig

CAMERA_NAMES = (
    "CAM_FRONT_LEFT",
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_BACK_LEFT",
    "CAM_BACK",
    "CAM_BACK_RIGHT",
)
# Yaw (deg, ego frame, left positive) and mounting (x, y) in metres, close to the nuScenes rig.
_MOUNTS = {
    "CAM_FRONT_LEFT": (55.0, 1.5, 0.5),
    "CAM_FRONT": (0.0, 1.7, 0.0),
    "CAM_FRONT_RIGHT": (-55.0, 1.5, -0.5),
    "CAM_BACK_LEFT": (110.0, 1.0, 0.5),
    "CAM_BACK": (180.0, 0.0, 0.0),
    "CAM_BACK_RIGHT": (-110.0, 1.0, -0.5),
}


@dataclass(frozen=True)
class CameraRig:
    """K [6, 3, 3] and cam2ego [6, 4, 4] (camera axes: x right, y down, z forward) of the six cameras."""

    K: np.ndarray
    cam2ego: np.ndarray
    height_px: int
    width_px: int
    names: tuple[str, ...] = CAMERA_NAMES

    @property
    def ego2cam(self) -> np.ndarray:
        R = self.cam2ego[:, :3, :3]
        t = self.cam2ego[:, :3, 3:]
        out = np.zeros_like(self.cam2ego)
        out[:, :3, :3] = np.swapaxes(R, 1, 2)
        out[:, :3, 3:] = -np.swapaxes(R, 1, 2) @ t
        out[:, 3, 3] = 1.0
        return out

    def project(self, points_ego: np.ndarray, near_m: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project [P, 3] ego points into every camera.

        Returns uv [6, P, 2] pixel coordinates (u right, v down; pixel centres at +0.5), depth [6, P]
        (camera z, metres), and visible [6, P]: in front of the camera and inside the image.
        """
        pts = np.asarray(points_ego, dtype=np.float64)
        E = self.ego2cam
        cam = np.einsum("nij,pj->npi", E[:, :3, :3], pts) + E[:, None, :3, 3]  # (6, P, 3)
        depth = cam[..., 2]
        safe = np.where(depth > near_m, depth, np.inf)
        pix = np.einsum("nij,npj->npi", self.K, cam)  # (6, P, 3)
        uv = pix[..., :2] / safe[..., None]
        visible = (
            (depth > near_m)
            & (uv[..., 0] >= 0)
            & (uv[..., 0] < self.width_px)
            & (uv[..., 1] >= 0)
            & (uv[..., 1] < self.height_px)
        )
        return uv, depth, visible


def camera_rotation(yaw_rad: float) -> np.ndarray:
    """[3, 3] rotation whose columns are the camera's x (right), y (down), z (forward) axes in ego."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    forward = np.array([c, s, 0.0])
    right = np.array([s, -c, 0.0])
    down = np.array([0.0, 0.0, -1.0])
    return np.stack([right, down, forward], axis=1)


def build_rig(cfg: CameraConfig) -> CameraRig:
    Ks, poses = [], []
    for name in CAMERA_NAMES:
        yaw_deg, mx, my = _MOUNTS[name]
        hfov = np.deg2rad(cfg.back_hfov_deg if name == "CAM_BACK" else cfg.hfov_deg)
        f = (cfg.width_px / 2.0) / np.tan(hfov / 2.0)
        Ks.append(np.array([[f, 0.0, cfg.width_px / 2.0], [0.0, f, cfg.principal_row_frac * cfg.height_px], [0, 0, 1]]))
        T = np.eye(4)
        T[:3, :3] = camera_rotation(np.deg2rad(yaw_deg))
        T[:3, 3] = (mx, my, cfg.mount_height_m)
        poses.append(T)
    return CameraRig(K=np.stack(Ks), cam2ego=np.stack(poses), height_px=cfg.height_px, width_px=cfg.width_px)
