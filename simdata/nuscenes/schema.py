"""What the nuScenes format fixes, for the exporter and the reader alike: table names, the categories and
visibility levels used here, tokens, quaternions (w, x, y, z) and the map mask's pixel frame.

The nuScenes global frame is right-handed with z up, as this project's world; an export shifts the world by a
per-scene offset so that map pixels are non-negative (the devkit's MapMask puts the global origin at the map's
bottom-left corner).
"""

from __future__ import annotations

import hashlib

import numpy as np

from simdata.visibility import visibility_level

# The tables nuscenes.NuScenes loads, in its order.
TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose", "log",
          "scene", "sample", "sample_data", "sample_annotation", "map")  # fmt: skip
VERSIONS = ("v1.0-mini", "v1.0-trainval")
LIDAR = "LIDAR_TOP"
KEYFRAME_US = 500_000  # 2 Hz keyframes, integer microseconds
MAP_RESOLUTION_M = 0.1  # the devkit's native map resolution (MapMask asserts >= 0.1)

# simdata.config.CLASSES -> the nuScenes category an export writes.
CATEGORY_OF_CLASS = {"car": "vehicle.car", "truck": "vehicle.truck", "bus": "vehicle.bus.rigid"}
# Reading: every vehicle.* category (FIERY's rule) -> one of this project's classes; the rest are not read.
CLASS_OF_CATEGORY_PREFIX = (
    ("vehicle.bus.", "bus"),
    ("vehicle.truck", "truck"),
    ("vehicle.construction", "truck"),
    ("vehicle.trailer", "truck"),
    ("vehicle.", "car"),  # car, emergency.*, motorcycle, bicycle
)
# nuScenes visibility tokens "1".."4" (simdata.visibility.LEVEL_BOUNDS): token, level name
VISIBILITY_LEVELS = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))
ATTRIBUTES = ("vehicle.moving", "vehicle.stopped")
MOVING_MPS = 0.5  # an export labels a vehicle faster than this "vehicle.moving"


def token(*parts: object) -> str:
    """A deterministic 32-hex-digit token (nuScenes tokens have that form) naming one record."""
    return hashlib.sha256("/".join(map(str, parts)).encode()).hexdigest()[:32]


def class_of_category(name: str) -> str | None:
    """This project's class of a nuScenes category name, or None for a category that is not a vehicle."""
    for prefix, cls in CLASS_OF_CATEGORY_PREFIX:
        if name.startswith(prefix):
            return cls
    return None


def visibility_token(fraction: np.ndarray) -> list[str]:
    """The visibility token ("1".."4") of each visible fraction in [0, 1] (simdata.visibility's levels)."""
    return [str(level) for level in visibility_level(fraction)]


def quaternion_from_yaw(yaw: float) -> list[float]:
    """(w, x, y, z) of a rotation by yaw about z."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def quaternion_from_matrix(R: np.ndarray) -> list[float]:
    """(w, x, y, z), w >= 0, of a [3, 3] rotation matrix (Shepperd's method: divide by the largest term)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.trace(R)
    if t > max(R[0, 0], R[1, 1], R[2, 2]):
        w = np.sqrt(1.0 + t) / 2
        q = [w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        v = np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k]) / 2
        q = [0.0] * 4
        q[0] = (R[k, j] - R[j, k]) / (4 * v)
        q[1 + i] = v
        q[1 + j] = (R[j, i] + R[i, j]) / (4 * v)
        q[1 + k] = (R[k, i] + R[i, k]) / (4 * v)
    q = np.asarray(q) / np.linalg.norm(q)
    return [float(x) for x in (q if q[0] >= 0 else -q)]


def matrix_from_quaternion(q: list[float] | np.ndarray) -> np.ndarray:
    """The [3, 3] rotation of a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def pose_from_record(record: dict) -> np.ndarray:
    """The [4, 4] transform of a record with `translation` [3] and `rotation` (w, x, y, z)."""
    T = np.eye(4)
    T[:3, :3] = matrix_from_quaternion(record["rotation"])
    T[:3, 3] = record["translation"]
    return T


def map_pixel_transform(map_height_px: int) -> np.ndarray:
    """[3, 3] affine map from global (x, y, 1) to map mask pixel (col, row, 1), as the devkit's MapMask has it:
    col = x / res, row = height - y / res (the global origin at the bottom-left corner)."""
    r = MAP_RESOLUTION_M
    return np.array([[1 / r, 0.0, 0.0], [0.0, -1 / r, float(map_height_px)], [0.0, 0.0, 1.0]])
