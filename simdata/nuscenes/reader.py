"""NuScenesDataset: any nuScenes-format folder (the real dataset or `fiptr export-nuscenes`) as samples with the
keys and shapes of SimBEVDataset (DESIGN.md's sample table).

Keyframes only (2 Hz; sweeps and the 12 Hz camera frames are not read). A scene gives windows of
`labels.past_frames` past and `labels.future_frames` future keyframes. The label frame of a keyframe is its
LIDAR_TOP sample's ego pose made planar (x, y, yaw), as the peers have it. Boxes, instance maps, backward flow
and future boxes come from the annotations through the same code as the synthetic labels
(simdata.sample.window_labels); velocity is the devkit's `box_velocity` (prev/next annotations over their
timestamps). Instances are the vehicle.* annotations of the present keyframe inside the BEV range that pass
a TargetRule (nuScenes: the peers' visibility level >= 2; an export: its own pixel rule). Images are resized to the
config's width and cropped from the top (the sky) to its height, with the intrinsics changed to match. The
drivable area is read from the log's map mask. Without lidar there is no depth key (training skips the
depth loss).
"""

from __future__ import annotations

import json
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from simdata.cameras import CAMERA_NAMES
from simdata.config import CLASSES, DatasetConfig, from_dict, to_dict
from simdata.conventions import LabelConvention, counted_instances
from simdata.dataset import WindowDataset, camera_images
from simdata.geometry import BEVGrid, invert_pose, pose_matrix, yaw_of
from simdata.nuscenes.export import EXPORT_RECORD, SPLITS_FILE, read_export_record
from simdata.nuscenes.schema import (
    LIDAR,
    VERSIONS,
    class_of_category,
    map_pixel_transform,
    matrix_from_quaternion,
    pose_from_record,
)
from simdata.nuscenes.splits import official_split
from simdata.nuscenes.tables import NuScenesTables
from simdata.sample import frame_slice, select_targets, window_labels, window_presents
from simdata.storage import SPLITS, DatasetError


@dataclass(frozen=True)
class TargetRule:
    """Which present-frame annotations are instances: FIERY and PowerBEV drop visibility level 1 (0-40 %);
    `min_points = 1` also drops boxes no lidar or radar point hit (mmdet3d's valid_flag, BEVerse). An export's
    num_lidar_pts is its visible pixel count, so `min_visibility = 1, min_points = labels.min_visible_pixels`
    is this project's pixel rule (the default for an export, so it reads back as the dataset it came from)."""

    min_visibility: int = 2
    min_points: int = 0


def find_version(root: Path) -> str:
    """The one version folder (v1.0-mini, v1.0-trainval, ...) of a nuScenes-format folder."""
    found = sorted(p.name for p in Path(root).iterdir() if p.is_dir() and (p / "sample.json").is_file())
    if len(found) != 1:
        raise DatasetError(f"{root}: expected one version folder holding sample.json (such as "
                           f"{' or '.join(VERSIONS)}), found {found or 'none'}")  # fmt: skip
    return found[0]


def is_nuscenes_folder(root: Path) -> bool:
    """True for a folder laid out as nuScenes (a version folder with the tables), False otherwise."""
    root = Path(root)
    return root.is_dir() and any((p / "sample.json").is_file() for p in root.iterdir() if p.is_dir())


def planar(T: np.ndarray) -> np.ndarray:
    """The x, y, yaw part of a [4, 4] pose (the peers' label frame drops z, roll and pitch)."""
    return pose_matrix(T[0, 3], T[1, 3], float(yaw_of(T)))


class NuScenesDataset(WindowDataset):
    """Samples of one split of a nuScenes-format folder (module docstring).

    Args:
        root: the folder (holds the version folder, samples/, maps/).
        split: "train", "val" or "test": a splits.json beside the tables names its scenes, else the official
            split (v1.0-mini: mini_train, and mini_val for both val and test; v1.0-trainval: train, and val for
            both val and test, as the peers score on val).
        config: grid, window and image size of a folder that is not an export (an export has those of the
            dataset it came from, whatever is given).
        rule: which present-frame annotations are instances (TargetRule; an export's default is the pixel rule
            of the dataset it came from, another folder's the peers' visibility rule).
        maps_cached: map masks kept decoded (nuScenes has 4, of up to some hundred MB each).
        convention: which vehicles the `instance` maps count where the peers disagree (simdata.conventions).
    """

    def __init__(self, root: str | Path, split: str = "train", *, config: DatasetConfig | None = None,
                 cameras: bool = True, augment: bool = False, seed: int = 0, rule: TargetRule | None = None,
                 convention: LabelConvention | None = None, maps_cached: int = 4) -> None:  # fmt: skip
        if split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        self.root = Path(root)
        export = read_export_record(self.root)
        if export is not None:
            try:
                config = from_dict(DatasetConfig, export["config"])
            except (KeyError, ValueError, TypeError) as e:
                raise DatasetError(f"{self.root / EXPORT_RECORD}: field 'config' is invalid ({e})") from e
        elif config is None:
            raise ValueError(f"{self.root}: a nuScenes folder needs a DatasetConfig (--preset) for its grid, "
                             "window and image size")  # fmt: skip
        if rule is None:
            pixels = TargetRule(min_visibility=1, min_points=config.labels.min_visible_pixels)
            rule = pixels if export is not None else TargetRule()
        self.config, self.grid = config, BEVGrid.from_config(config.grid)
        self.centres = self.grid.cell_centres().reshape(-1, 2)  # [H W, 2] ego (x, y), where drivable() samples
        self.split, self.cameras, self.augment, self.seed, self.rule = split, cameras, augment, seed, rule
        self.convention = convention or LabelConvention()
        version = find_version(self.root)
        self.tables = NuScenesTables(self.root, version)
        names = self.split_scenes(version, split)
        scenes = [s for s in self.tables.rows["scene"] if s["name"] in names]
        self.scenes = [self.read_scene(s) for s in scenes]
        # an export's scenes keep their episode's index (what fiptr eval --episode names)
        episode = {name: v.get("episode") for name, v in (export or {}).get("scenes", {}).items()}
        location = {log["token"]: log.get("location", "") for log in self.tables.rows["log"]}
        self.records = [{"index": episode.get(s["name"], k), "name": s["name"], "split": split,
                         "frames": len(sc["ego_pose"]), "scenario": location[s["log_token"]]}
                        for k, (s, sc) in enumerate(zip(scenes, self.scenes))]  # fmt: skip
        self.index = [(k, p) for k, r in enumerate(self.records) for p in window_presents(r["frames"], config.labels)]
        self.manifest = {"config": to_dict(config)}  # what fiptr's checkpoint checks read
        self._maps: OrderedDict[str, np.ndarray] = OrderedDict()
        self.maps_cached = maps_cached
        self.epoch = 0

    def split_scenes(self, version: str, split: str) -> set[str]:
        path = self.root / version / SPLITS_FILE
        held = {s["name"] for s in self.tables.rows["scene"]}
        if not path.is_file():
            return official_split(version, split, held)
        try:
            names = json.loads(path.read_text()).get(split)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError) as e:
            raise DatasetError(f"{path}: expected an object of scene name lists under train, val and test ({e})") from e
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise DatasetError(f"{path}: field {split!r} is {names!r}, expected a list of scene names")
        missing = sorted(set(names) - held)
        if missing:
            raise DatasetError(f"{path}: {split} names scene {missing[0]!r}, which scene.json does not hold")
        return set(names)

    def read_scene(self, scene: dict) -> dict[str, Any]:
        """A scene as the arrays window_labels reads (world = nuScenes global), plus what images and maps need."""
        t = self.tables
        samples = t.scene_samples(scene)
        poses, boxes, tracks, classes, seen, levels, offsets = [], [], [], [], [], [], [0]
        for s in samples:
            data = t.keyframe_data.get(s["token"], {})
            if LIDAR not in data:
                raise DatasetError(f"{t.file('sample_data')}: sample {s['token']} has no {LIDAR} keyframe")
            poses.append(planar(pose_from_record(t.by_token["ego_pose"][data[LIDAR]["ego_pose_token"]])))
            kept = 0
            for a in t.annotations.get(s["token"], []):
                inst = t.by_token["instance"][a["instance_token"]]
                cls = class_of_category(t.by_token["category"][inst["category_token"]]["name"])
                if cls is None:
                    continue
                boxes.append(self.box(a))
                tracks.append(t.instance_index[a["instance_token"]])
                classes.append(CLASSES.index(cls))
                points = int(a.get("num_lidar_pts", 0)) + int(a.get("num_radar_pts", 0))
                levels.append(int(a.get("visibility_token") or 0))
                seen.append(levels[-1] >= self.rule.min_visibility and points >= self.rule.min_points)
                kept += 1
            offsets.append(offsets[-1] + kept)
        order = []  # boxes of a frame in track order, as the synthetic shards have them
        for f in range(len(samples)):
            rows = list(range(offsets[f], offsets[f + 1]))
            order += sorted(rows, key=lambda r: tracks[r])
        return {
            "ego_pose": np.stack(poses), "boxes": np.array(boxes, np.float64).reshape(-1, 9)[order],
            "box_track_id": np.array(tracks, np.int64)[order], "box_class": np.array(classes, np.int64)[order],
            "seen": np.array(seen, bool)[order], "level": np.array(levels, np.int64)[order],
            "frame_offsets": np.array(offsets, np.int64),
            "samples": samples, "log": scene["log_token"],
        }  # fmt: skip

    def box(self, a: dict) -> list[float]:
        """(x, y, z, l, w, h, yaw, vx, vy) in global of an annotation (nuScenes size is w, l, h)."""
        R = matrix_from_quaternion(a["rotation"])
        w, l, h = a["size"]
        return [*a["translation"], l, w, h, float(np.arctan2(R[1, 0], R[0, 0])), *self.velocity(a)]

    def velocity(self, a: dict) -> tuple[float, float]:
        """The devkit's box_velocity in the plane: centre difference over prev/next (one side at a track's end),
        0 when the annotations are more than 1.5 s apart (3 s with both sides) or the track has one box."""
        anns, samples = self.tables.by_token["sample_annotation"], self.tables.by_token["sample"]
        first = anns[a["prev"]] if a["prev"] else a  # the links were checked (NuScenesTables)
        last = anns[a["next"]] if a["next"] else a
        if first is last:
            return 0.0, 0.0
        dt = (samples[last["sample_token"]]["timestamp"] - samples[first["sample_token"]]["timestamp"]) * 1e-6
        if dt <= 0 or dt > (3.0 if a["prev"] and a["next"] else 1.5):
            return 0.0, 0.0
        d = np.subtract(last["translation"][:2], first["translation"][:2]) / dt
        return float(d[0]), float(d[1])

    def get(self, i: int, epoch: int) -> dict[str, torch.Tensor]:
        k, present = self.locate(i)
        scene = self.scenes[k]
        sl = frame_slice(scene, present)
        tracks = select_targets(scene, present, self.grid, scene["seen"][sl])
        sample = window_labels(scene, present, self.grid, self.config.labels, tracks)
        if not self.convention.is_default:
            sample["instance"] = counted_instances(scene, present, self.grid, self.config.labels, tracks,
                                                   self.convention, lambda f: scene["seen"][frame_slice(scene, f)],
                                                   lambda f: scene["level"][frame_slice(scene, f)])  # fmt: skip
        sample["drivable"] = self.drivable(scene, present)
        if self.cameras:
            sample.update(self.camera_arrays(scene, present, epoch, i))
        return {key: torch.from_numpy(np.ascontiguousarray(v)) for key, v in sample.items()}

    def drivable(self, scene: dict[str, Any], present: int) -> np.ndarray:
        """[H, W] bool: the log's map mask at every cell centre of the present frame (outside the map: False)."""
        record = self.tables.map_of_log.get(scene["log"])
        if record is None:
            return np.zeros((self.grid.H, self.grid.W), bool)
        mask = self.map_mask(record)
        P = scene["ego_pose"][present]
        xy = self.centres @ P[:2, :2].T + P[:2, 3]
        A = map_pixel_transform(mask.shape[0])
        px = np.round(xy @ A[:2, :2].T + A[:2, 2]).astype(np.int64)
        inside = (px[:, 0] >= 0) & (px[:, 0] < mask.shape[1]) & (px[:, 1] >= 0) & (px[:, 1] < mask.shape[0])
        out = np.zeros(len(px), bool)
        out[inside] = mask[px[inside, 1], px[inside, 0]] == 255  # as the devkit's MapMask.is_on_mask
        return out.reshape(self.grid.H, self.grid.W)

    def map_mask(self, record: dict) -> np.ndarray:
        if record["token"] not in self._maps:
            path = self.tables.path(record["filename"], "map", record["token"])
            mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if mask is None:
                raise DatasetError(f"{path}: cannot read the map mask of map {record['token']}")
            self._maps[record["token"]] = mask
            while len(self._maps) > self.maps_cached:
                self._maps.popitem(last=False)
        return self._maps[record["token"]]

    def camera_arrays(self, scene: dict[str, Any], present: int, epoch: int, i: int) -> dict[str, np.ndarray]:
        """images [T_in, 6, 3, h, w] (normalised), intrinsics [T_in, 6, 3, 3], cam2ego [T_in, 6, 4, 4] (camera to
        the frame's label frame, through the camera's own ego pose)."""
        cam = self.config.camera
        images, Ks, cams = [], [], []
        for f in range(present - self.config.labels.past_frames + 1, present + 1):
            sample = scene["samples"][f]
            label_from_global = invert_pose(scene["ego_pose"][f])
            frame_images, frame_K, frame_T = [], [], []
            for ch in CAMERA_NAMES:
                sd = self.tables.keyframe_data.get(sample["token"], {}).get(ch)
                if sd is None:
                    raise DatasetError(f"{self.tables.file('sample_data')}: sample {sample['token']} has no {ch} "
                                       "keyframe")  # fmt: skip
                calib = self.tables.by_token["calibrated_sensor"][sd["calibrated_sensor_token"]]
                ego = pose_from_record(self.tables.by_token["ego_pose"][sd["ego_pose_token"]])
                K0 = np.asarray(calib["camera_intrinsic"], np.float64)
                if K0.shape != (3, 3):
                    raise DatasetError(f"{self.tables.file('calibrated_sensor')}: calibrated_sensor {calib['token']}: "
                                       f"{ch} has no 3 x 3 camera_intrinsic")  # fmt: skip
                image, K = self.read_image(sd, K0, cam.height_px, cam.width_px)
                frame_images.append(image)
                frame_K.append(K)
                frame_T.append(label_from_global @ ego @ pose_from_record(calib))
            images.append(frame_images)
            Ks.append(frame_K)
            cams.append(frame_T)
        rng = np.random.default_rng([self.seed, epoch, i]) if self.augment else None
        out = camera_images(np.asarray(images), rng)  # (T_in, 6, 3, h, w) uint8
        return {"images": out, "intrinsics": np.asarray(Ks, np.float32), "cam2ego": np.asarray(cams, np.float32)}

    def read_image(self, sd: dict, K: np.ndarray, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        """A keyframe image as [3, h, w] RGB: resized to width w, then its top rows (sky) cropped to height h
        (or zero rows added at the top); K scaled and shifted to match."""
        path = self.tables.path(sd["filename"], "sample_data", sd["token"])
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DatasetError(f"{path}: cannot read the image of sample_data {sd['token']}")
        h0, w0 = bgr.shape[:2]
        rh = int(round(h0 * w / w0))
        if (rh, w) != (h0, w0):
            bgr = cv2.resize(bgr, (w, rh), interpolation=cv2.INTER_AREA)
        top = rh - h
        canvas = bgr[top:] if top >= 0 else np.concatenate([np.zeros((-top, w, 3), bgr.dtype), bgr])
        K = K.copy()
        K[0] *= w / w0  # each axis by its own factor: rh is rounded
        K[1] *= rh / h0
        K[1, 2] -= top
        return np.ascontiguousarray(canvas[..., ::-1].transpose(2, 0, 1)), K
