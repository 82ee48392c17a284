"""`fiptr export-nuscenes DATA --out DIR`: a synthetic dataset as a nuScenes-format folder.

The folder is what `nuscenes.NuScenes(version, dataroot=DIR)` opens: the 13 tables under DIR/VERSION/, the
keyframe images under DIR/samples/CAM_*/ (PNG, lossless), an empty point cloud per keyframe under
DIR/samples/LIDAR_TOP/ (an identity LIDAR_TOP calibration, so its ego pose is the label frame as the peers
expect), and a drivable-area map mask per log under DIR/maps/. Beside the tables, `splits.json` names the
scenes of this project's train/val/test splits, and DIR/fiptr_export.json records the source dataset.

Synthetic stand-ins, written down: `num_lidar_pts` is the most pixels any camera shows of the box (so visible
boxes pass the peers' `valid_flag`), the visibility level bins the visible fraction estimated from pixels,
`vehicle.moving` means faster than 0.5 m/s, and a scene's log is its own simulated location. nuScenes stores
no velocity; a reader takes it from the annotations' prev/next links and timestamps (the devkit's
`box_velocity`).

The folder is built under a temporary name beside DIR and renamed when whole, so DIR is complete or absent.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from simdata.blas import call_pinned, generation_core
from simdata.cameras import CAMERA_NAMES, CameraRig
from simdata.config import CLASSES, DatasetConfig, from_dict
from simdata.geometry import VX, VY, YAW, invert_pose, transform_boxes, yaw_of
from simdata.nuscenes.schema import (
    ATTRIBUTES,
    CATEGORY_OF_CLASS,
    KEYFRAME_US,
    LIDAR,
    MAP_RESOLUTION_M,
    MOVING_MPS,
    TABLES,
    VERSIONS,
    VISIBILITY_LEVELS,
    map_pixel_transform,
    quaternion_from_matrix,
    quaternion_from_yaw,
    token,
    visibility_token,
)
from simdata.nuscenes.splits import export_names
from simdata.sample import frame_slice
from simdata.storage import dataset_digest, episode_path, load_shard, read_manifest, verify_shard
from simdata.visibility import visible_fraction

EXPORT_RECORD = "fiptr_export.json"
EXPORT_FORMAT = "fiptr-nuscenes-export"
SPLITS_FILE = "splits.json"
CHANNELS = (*CAMERA_NAMES, LIDAR)
FIRST_US = 1_700_000_000_000_000
SCENE_GAP_US = 10_000_000  # scenes follow each other 10 s apart


def scene_names(records: Sequence[Mapping[str, Any]], version: str) -> dict[int, str]:
    """Episode index -> scene name: official names of the version's splits (simdata.nuscenes.splits), so that
    the peers' unchanged split code trains on the train episodes and scores on the test episodes."""
    names, out = export_names(version), dict[int, str]()
    for split, pool in names.items():
        episodes = sorted(r["index"] for r in records if r["split"] == split)
        if len(episodes) > len(pool):
            hint = "; export with --version v1.0-trainval" if version == "v1.0-mini" else ""
            raise ValueError(f"--version {version}: has {len(pool)} scene names for {split} episodes, the dataset "
                             f"has {len(episodes)}{hint}")  # fmt: skip
        out.update(zip(episodes, pool))
    return out


def static_tables() -> dict[str, list[dict[str, Any]]]:
    """The tables every export shares: categories, attributes, visibility levels, sensors."""
    return {
        "category": [
            {"token": token("category", name), "name": name, "description": f"simulated {cls}"}
            for cls, name in CATEGORY_OF_CLASS.items()
        ],  # fmt: skip
        "attribute": [{"token": token("attribute", a), "name": a, "description": a} for a in ATTRIBUTES],
        "visibility": [
            {"token": t, "level": level, "description": f"visibility of whole object is {level[1:]} %"}
            for t, level in VISIBILITY_LEVELS
        ],  # fmt: skip
        "sensor": [
            {"token": token("sensor", ch), "channel": ch, "modality": "lidar" if ch == LIDAR else "camera"}
            for ch in CHANNELS
        ],  # fmt: skip
    }


def scene_offset(shard: dict[str, np.ndarray], margin_m: float) -> tuple[np.ndarray, tuple[int, int]]:
    """The world -> global shift that puts everything a scene holds `margin_m` inside a non-negative map, and
    that map's (height, width) in pixels."""
    pts = np.concatenate([shard["road_quads"].reshape(-1, 2), shard["ego_pose"][:, :2, 3], shard["boxes"][:, :2]])
    lo, hi = pts.min(0) - margin_m, pts.max(0) + margin_m
    size = np.ceil((hi - lo) / MAP_RESOLUTION_M).astype(int)
    return -lo, (int(size[1]), int(size[0]))


def drivable_map(quads_global: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """[H, W] uint8 map mask (255 = drivable) of [Q, 4, 2] global road quads, in the devkit's pixel frame."""
    canvas = np.zeros(shape, dtype=np.uint8)
    A = map_pixel_transform(shape[0])
    shift = 2
    # the devkit rounds a point's pixel coordinates, so pixel (c, r) stands for the global point at its centre
    pts = quads_global @ A[:2, :2].T + A[:2, 2]
    for quad in np.round(pts * (1 << shift)).astype(np.int32):
        cv2.fillConvexPoly(canvas, quad, 255, lineType=cv2.LINE_8, shift=shift)
    return canvas


class SceneWriter:
    """Appends one episode's records to the tables and writes its files under `root`."""

    def __init__(self, root: Path, tables: dict[str, list[dict[str, Any]]], cfg: DatasetConfig) -> None:
        self.root, self.tables = root, tables
        g = cfg.grid
        # the map reaches past the farthest grid corner around any ego pose, rotated any way, by a cell
        self.map_margin_m = float(np.hypot(max(-g.x_min_m, g.x_max_m), max(-g.y_min_m, g.y_max_m))) + g.resolution_m
        self.start_us = FIRST_US

    def add(self, record: dict[str, Any], name: str, shard: dict[str, np.ndarray]) -> None:
        offset, map_shape = scene_offset(shard, self.map_margin_m)
        h, w = shard["images"].shape[-2:]
        rig = CameraRig(shard["intrinsics"], shard["cam2ego"], int(h), int(w))
        log, map_tok, scene = token("log", name), token("map", name), token("scene", name)
        self.write(f"maps/{map_tok}.png", png(drivable_map(shard["road_quads"] + offset, map_shape)))
        self.tables["log"].append({"token": log, "logfile": f"{name}-{record['scenario']}", "vehicle": "simulated",
                                   "date_captured": "2026-01-01", "location": f"sim-{record['scenario']}"})  # fmt: skip
        self.tables["map"].append({"token": map_tok, "log_tokens": [log], "category": "semantic_prior",
                                   "filename": f"maps/{map_tok}.png"})  # fmt: skip
        for c, ch in enumerate(CHANNELS):
            cam = c < len(CAMERA_NAMES)
            T = shard["cam2ego"][c] if cam else np.eye(4)
            self.tables["calibrated_sensor"].append({
                "token": token("calibrated_sensor", name, ch), "sensor_token": token("sensor", ch),
                "translation": T[:3, 3].tolist(), "rotation": quaternion_from_matrix(T[:3, :3]),
                "camera_intrinsic": shard["intrinsics"][c].tolist() if cam else []})  # fmt: skip
        frames = len(shard["ego_pose"])
        stamps = [self.start_us + f * KEYFRAME_US for f in range(frames)]
        self.start_us = stamps[-1] + SCENE_GAP_US
        samples = [token("sample", name, f) for f in range(frames)]
        about = f"simulated {record['scenario']}, seed {record['seed']}"
        self.tables["scene"].append({"token": scene, "log_token": log, "nbr_samples": frames, "name": name,
                                     "first_sample_token": samples[0], "last_sample_token": samples[-1],
                                     "description": about})  # fmt: skip
        for f in range(frames):
            self.tables["sample"].append({"token": samples[f], "timestamp": stamps[f], "scene_token": scene,
                                          "prev": samples[f - 1] if f else "",
                                          "next": samples[f + 1] if f + 1 < frames else ""})  # fmt: skip
            self.add_keyframe(name, f, frames, stamps[f], samples[f], shard, offset)
        self.add_annotations(name, shard, offset, samples, rig)

    def add_keyframe(self, name: str, f: int, frames: int, stamp: int, sample: str,
                     shard: dict[str, np.ndarray], offset: np.ndarray) -> None:  # fmt: skip
        pose = shard["ego_pose"][f]
        for c, ch in enumerate(CHANNELS):
            cam = c < len(CAMERA_NAMES)
            ego_tok = token("ego_pose", name, f, ch)
            self.tables["ego_pose"].append({"token": ego_tok, "timestamp": stamp,
                                            "translation": [*(pose[:2, 3] + offset).tolist(), 0.0],
                                            "rotation": quaternion_from_yaw(float(yaw_of(pose)))})  # fmt: skip
            filename = f"samples/{ch}/{name}__{ch}__{stamp}." + ("png" if cam else "pcd.bin")
            if cam:
                image = np.ascontiguousarray(shard["images"][f, c].transpose(1, 2, 0)[..., ::-1])  # RGB -> BGR
                self.write(filename, png(image))
            else:
                self.write(filename, b"")  # no lidar: a point cloud of no points (float32 x 5 per point)
            h, w = (shard["images"].shape[-2:]) if cam else (0, 0)
            self.tables["sample_data"].append({
                "token": token("sample_data", name, f, ch), "sample_token": sample, "ego_pose_token": ego_tok,
                "calibrated_sensor_token": token("calibrated_sensor", name, ch), "timestamp": stamp,
                "fileformat": "png" if cam else "pcd", "is_key_frame": True, "height": int(h), "width": int(w),
                "filename": filename, "prev": token("sample_data", name, f - 1, ch) if f else "",
                "next": token("sample_data", name, f + 1, ch) if f + 1 < frames else ""})  # fmt: skip

    def add_annotations(self, name: str, shard: dict[str, np.ndarray], offset: np.ndarray,
                        samples: list[str], rig: CameraRig) -> None:  # fmt: skip
        """sample_annotation rows track by track (in track-id order), linked frame to frame; instance rows in
        track-id order."""
        tracks: dict[int, list[tuple[int, int]]] = {}  # track -> [(frame, row)]
        for f in range(len(shard["ego_pose"])):
            for row in range(*frame_slice(shard, f).indices(len(shard["boxes"]))):
                tracks.setdefault(int(shard["box_track_id"][row]), []).append((f, row))
        levels: dict[int, str] = {}
        for f in range(len(shard["ego_pose"])):
            sl = frame_slice(shard, f)
            ego = transform_boxes(invert_pose(shard["ego_pose"][f]), shard["boxes"][sl])
            rows = range(*sl.indices(len(shard["boxes"])))
            frac = visible_fraction(rig, ego, shard["box_visible_px"][sl].astype(np.float64))
            levels.update(zip(rows, visibility_token(frac)))
        for track in sorted(tracks):
            seen = tracks[track]
            anns = [token("sample_annotation", name, track, f) for f, _ in seen]
            for k, (f, row) in enumerate(seen):
                b = shard["boxes"][row]
                attribute = token("attribute", ATTRIBUTES[0 if float(np.hypot(b[VX], b[VY])) > MOVING_MPS else 1])
                self.tables["sample_annotation"].append({
                    "token": anns[k], "sample_token": samples[f], "instance_token": token("instance", name, track),
                    "visibility_token": levels[row], "attribute_tokens": [attribute],
                    "translation": [float(b[0] + offset[0]), float(b[1] + offset[1]), float(b[2])],
                    "size": [float(b[4]), float(b[3]), float(b[5])], "rotation": quaternion_from_yaw(float(b[YAW])),
                    "prev": anns[k - 1] if k else "", "next": anns[k + 1] if k + 1 < len(anns) else "",
                    "num_lidar_pts": int(shard["box_visible_px"][row]), "num_radar_pts": 0})  # fmt: skip
            category = CATEGORY_OF_CLASS[CLASSES[int(shard["box_class"][seen[0][1]])]]
            self.tables["instance"].append({
                "token": token("instance", name, track), "category_token": token("category", category),
                "nbr_annotations": len(anns), "first_annotation_token": anns[0],
                "last_annotation_token": anns[-1]})  # fmt: skip

    def write(self, rel: str, data: bytes) -> None:
        write_file(self.root, rel, data)


def write_file(root: Path, rel: str, data: bytes) -> None:
    """root/rel, plainly: the whole folder is renamed into place when complete (building)."""
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)


def json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=1) + "\n").encode()


def png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise RuntimeError(f"OpenCV could not encode a {image.shape} image as PNG")
    return buf.tobytes()


@contextmanager
def building(out: Path) -> Iterator[Path]:
    """A temporary folder beside `out`, renamed to `out` when the block ends and removed when it fails."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FileExistsError(f"--out {out}: exists and is not an empty folder; choose a new one")
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
        if out.exists():
            out.rmdir()
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def export_nuscenes(data: Path, out: Path, *, version: str = "v1.0-trainval", progress: bool = True) -> dict[str, Any]:
    """Write dataset `data` as a nuScenes-format folder `out` (module docstring); return fiptr_export.json. Its
    transforms run with the generator's pinned BLAS kernels (simdata.blas), so its bytes do not depend on the CPU."""
    if version not in VERSIONS:  # before a process is spawned for it
        raise ValueError(f"--version: expected one of {', '.join(VERSIONS)}, got {version!r}")
    return call_pinned("export_nuscenes", _export, Path(data), Path(out), version, progress)


def _export(data: Path, out: Path, version: str, progress: bool) -> dict[str, Any]:
    manifest = read_manifest(data)
    cfg = from_dict(DatasetConfig, manifest["config"])
    if abs(cfg.sim.keyframe_s * 1e6 - KEYFRAME_US) > 0.5:
        raise ValueError(f"{data}: keyframes are {cfg.sim.keyframe_s} s apart (config sim.keyframe_s); nuScenes "
                         f"keyframes are {KEYFRAME_US / 1e6} s apart")  # fmt: skip
    records = sorted(manifest["episodes"], key=lambda r: r["index"])
    names = scene_names(records, version)
    tables: dict[str, list[dict[str, Any]]] = {name: [] for name in TABLES} | static_tables()
    with building(out) as tmp:
        writer = SceneWriter(tmp, tables, cfg)
        for record in tqdm(records, desc="export", unit="scene", disable=not progress, dynamic_ncols=True):
            verify_shard(data, record)
            shard = load_shard(episode_path(data, record))
            writer.add(record, names[record["index"]], shard)
        for name, rows in tables.items():
            write_file(tmp, f"{version}/{name}.json", json_bytes(rows))
        splits = {s: [names[r["index"]] for r in records if r["split"] == s] for s in ("train", "val", "test")}
        write_file(tmp, f"{version}/{SPLITS_FILE}", json_bytes(splits))
        summary = {"format": EXPORT_FORMAT, "version": version, "source": str(data.resolve()),
                   "source_digest": dataset_digest(manifest), "openblas_core": generation_core(),
                   "config": manifest["config"],
                   "scenes": {names[r["index"]]: {"episode": r["index"], "split": r["split"],
                                                       "scenario": r["scenario"]} for r in records}}  # fmt: skip
        write_file(tmp, EXPORT_RECORD, json_bytes(summary))
    return summary


def read_export_record(root: Path) -> dict[str, Any] | None:
    """DIR/fiptr_export.json of an export, or None for another nuScenes-format folder."""
    path = Path(root) / EXPORT_RECORD
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(record, dict) or record.get("format") != EXPORT_FORMAT:
        raise ValueError(f"{path}: field 'format' is not {EXPORT_FORMAT!r}")
    return record
