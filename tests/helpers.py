"""Hand-built episode shards for label and dataset tests (no simulator, no renderer), and the environment of a
subprocess that runs the code under test."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from simdata.config import DatasetConfig, to_dict
from simdata.generate import make_manifest
from simdata.geometry import pose_matrix
from simdata.storage import MANIFEST, EpisodeRecord, write_json_atomic, write_shard

SOURCE = Path(__file__).resolve().parents[1]  # the code under test, for the subprocesses


def blas_env(core: str | None) -> dict[str, str]:
    """os.environ for a subprocess that runs the code under test with OpenBLAS core type `core`, or with the kernels
    the CPU picks itself for None (tests/conftest.py pins this process's)."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"} | {"PYTHONPATH": str(SOURCE)}
    return env | ({"OPENBLAS_CORETYPE": core} if core else {})


def make_shard(
    ego_poses: list[np.ndarray],
    boxes: list[np.ndarray],
    track_ids: list[list[int]],
    *,
    visible_px: int = 100,
    quads: np.ndarray | None = None,
    image_hw: tuple[int, int] = (8, 16),
) -> dict[str, np.ndarray]:
    """Shard arrays of an episode whose frames have the given world poses and world boxes [N_f, 9]."""
    F = len(ego_poses)
    h, w = image_hw
    offsets = np.cumsum([0] + [len(t) for t in track_ids]).astype(np.int64)
    all_boxes = np.concatenate([np.asarray(b, dtype=np.float64).reshape(-1, 9) for b in boxes])
    ids = np.concatenate([np.asarray(t, dtype=np.int64) for t in track_ids])
    if quads is None:
        quads = np.array([[[-500, 10], [-500, -10], [500, -10], [500, 10]]], dtype=np.float64)
    return {
        "images": np.full((F, 6, 3, h, w), 128, np.uint8),
        "depth": np.ones((F, 6, h, w), np.float16),
        "camera_instance": np.zeros((F, 6, h, w), np.uint16),
        "intrinsics": np.tile(np.eye(3), (6, 1, 1)),
        "cam2ego": np.tile(np.eye(4), (6, 1, 1)),
        "ego_pose": np.stack(ego_poses),
        "boxes": all_boxes,
        "box_track_id": ids,
        "box_class": np.zeros(len(ids), np.int64),
        "box_visible_px": np.full(len(ids), visible_px, np.int32),
        "frame_offsets": offsets,
        "road_quads": quads,
        "road_markings": np.zeros((0, 2, 2)),
        "scenario": np.array("highway"),
        "seed": np.array(0, dtype=np.int64),
        "end_reason": np.array("length"),
    }


def straight_episode(F: int = 8, ego_speed: float = 10.0, car_speed: float = 14.0, dt: float = 0.5):
    """Ego driving along +x; car 1 ahead driving faster in the next lane; car 2 parked beside the road."""
    poses, boxes, ids = [], [], []
    for f in range(F):
        poses.append(pose_matrix(ego_speed * dt * f, 0.0, 0.0))
        car = [12.0 + car_speed * dt * f, 3.5, 0.8, 4.5, 1.9, 1.6, 0.0, car_speed, 0.0]
        parked = [30.0, -8.0, 0.8, 4.6, 2.0, 1.5, 0.3, 0.0, 0.0]
        boxes.append(np.array([car, parked]))
        ids.append([7, 9])
    return poses, boxes, ids


def write_dataset(root: Path, shards: list[dict[str, np.ndarray]], splits: list[str], cfg: DatasetConfig,
                  scenarios: list[str] | None = None) -> None:  # fmt: skip
    """A dataset folder with the given shards and splits (and scenarios: highway by default), as `fiptr generate`
    would write it."""
    (root / "episodes").mkdir(parents=True)
    records: list[EpisodeRecord] = []
    for i, (arrays, split) in enumerate(zip(shards, splits)):
        file = f"episodes/ep{i:06d}.npz"
        digest = write_shard(root / file, arrays)
        records.append(
            {
                "index": i,
                "seed": i,
                "scenario": scenarios[i] if scenarios else "highway",
                "split": split,
                "file": file,
                "sha256": digest,
                "bytes": (root / file).stat().st_size,
                "frames": len(arrays["ego_pose"]),
                "boxes": len(arrays["boxes"]),
                "end_reason": "length",
            }
        )
    manifest = make_manifest(cfg, records, preset=None)
    assert manifest["config"] == to_dict(cfg)
    write_json_atomic(root / MANIFEST, manifest)


def straight_dataset(root: Path, splits: list[str], cfg: DatasetConfig) -> Path:
    """A dataset of one straight 8-frame episode per entry of `splits` (no simulator): for run-layer tests."""
    write_dataset(root, [make_shard(*straight_episode(F=8)) for _ in splits], splits, cfg)
    return root


def write_run_record(results: Path, suite: str, entry: str, seed: int, vpq: tuple[float, float], *,
                     steps: int = 1000, digest: str = "d1", box_loss: float | None = None,
                     revision: int = 2) -> None:  # fmt: skip
    """A finished run's record in results/small-SUITE/runs/ENTRY/seedSEED: IoU 0.5 / 0.4, VPQ near / far `vpq`,
    model revision `revision`; with `box_loss`, a box branch of that weight and its detection scores (mAP 0.25,
    mAVE 0.5)."""
    folder = results / f"small-{suite}" / "runs" / entry / f"seed{seed}"
    folder.mkdir(parents=True)
    metrics: dict = {"iou_near": 0.5, "iou_far": 0.4, "vpq_near": vpq[0], "vpq_far": vpq[1]}
    config: dict = {"train": {"steps": steps}}
    if box_loss is not None:
        metrics["detection"] = {"map": 0.25, "mave": 0.5}
        config["model"] = {"loss": {"box": box_loss}}
    record = {"entry": entry, "seed": seed, "metrics": metrics, "config": config, "model_revision": revision,
              "data_digest": digest}  # fmt: skip
    write_json_atomic(folder / "record.json", record)
