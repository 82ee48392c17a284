"""SimBEVDataset: windows of 3 past + 4 future frames cut from the episode shards, as dicts of tensors.

Keys and shapes are DESIGN.md's sample table, but images and depth are kept as stored: images uint8 0..255, which
the model's backbone normalises on its device (ImageNet statistics, IMAGE_MEAN / IMAGE_STD, for the backbone from
scratch), and depth float16, so a sample is a quarter (a half) of the float32 bytes to convert, stack, pass between
processes and copy to a GPU. Optional photometric augmentation (per-camera brightness/contrast and pixel noise) is
applied here, at load time, never to the stored images, and rounded back to uint8.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from statistics import NormalDist
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from simdata.cameras import CameraRig
from simdata.config import DatasetConfig, from_dict
from simdata.conventions import LabelConvention, counted_instances
from simdata.geometry import BEVGrid, invert_pose, transform_boxes
from simdata.sample import CAMERA_KEYS, LABEL_KEYS, build_labels, frame_slice, seen_by_pixels, window_presents
from simdata.storage import (
    FRAME_KEYS,
    SPLITS,
    DatasetError,
    episode_path,
    load_shard,
    read_manifest,
    verify_shard,
)
from simdata.visibility import visibility_level, visible_fraction

IMAGE_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32) * 255.0
IMAGE_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32) * 255.0
RAGGED_KEYS = ("boxes", "labels", "instance_ids", "track_ids", "future_boxes")


class WindowDataset(Dataset):
    """Samples that are windows of episodes: `records` (one per episode), `index` [(record, present frame)] and
    the epoch that seeds augmentation. Subclasses fill those and write `get`."""

    records: list[Any]
    index: list[tuple[int, int]]
    epoch: int = 0

    def __len__(self) -> int:
        return len(self.index)

    def set_epoch(self, epoch: int) -> None:
        """Changes the augmentation draws (call once per epoch, as with DistributedSampler)."""
        self.epoch = epoch

    def window(self, i: int) -> tuple[Any, int]:
        """The episode record and the present frame index of sample i."""
        k, present = self.index[i]
        return self.records[k], present

    def scenario(self, i: int) -> str:
        """The scenario of sample i's episode (on nuScenes: its log's location)."""
        return str(self.records[self.locate(i)[0]]["scenario"])

    def locate(self, i: int) -> tuple[int, int]:
        """(record, present frame) of sample i; an IndexError out of range."""
        if not 0 <= i < len(self):
            raise IndexError(f"sample {i} out of range for {len(self)} samples")
        return self.index[i]

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.get(i, self.epoch)

    def get(self, i: int, epoch: int) -> dict[str, torch.Tensor]:
        """Sample i with the augmentation draws of `epoch` (an IndexError out of range)."""
        raise NotImplementedError


class SimBEVDataset(WindowDataset):
    """Samples of one split of a dataset made by `fiptr generate`.

    Args:
        root: the dataset folder (holds manifest.json).
        split: "train", "val" or "test".
        cameras: load images, intrinsics, cam2ego and depth; False gives the label keys only (fast).
        verify: check every shard of the split against its manifest SHA-256 first.
        augment: photometric augmentation of the images, seeded by (seed, epoch, index).
        cache_shards: episodes whose labels are kept decoded per process (an episode gives many windows);
            the camera frames of a sample are read on their own (storage.FRAME_KEYS), never the episode's.
        convention: which vehicles the `instance` maps count where the peers disagree (simdata.conventions).
    """

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        *,
        cameras: bool = True,
        verify: bool = True,
        augment: bool = False,
        seed: int = 0,
        cache_shards: int = 8,
        convention: LabelConvention | None = None,
    ) -> None:
        if split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        try:
            self.config: DatasetConfig = from_dict(DatasetConfig, self.manifest["config"])
        except (ValueError, TypeError) as e:
            raise DatasetError(f"{self.root / 'manifest.json'}: field 'config' is invalid ({e})") from e
        self.grid = BEVGrid.from_config(self.config.grid)
        self.split, self.cameras, self.augment, self.seed = split, cameras, augment, seed
        self.records = [r for r in self.manifest["episodes"] if r["split"] == split]
        # resolved once (inside the dataset, as read_manifest checked), not per sample
        self.paths = [episode_path(self.root, r) for r in self.records]
        if verify:
            for r in self.records:
                verify_shard(self.root, r)
        self.index = [
            (k, p) for k, r in enumerate(self.records) for p in window_presents(r["frames"], self.config.labels)
        ]
        self.convention = convention = convention or LabelConvention()
        rig_keys = cameras or convention.min_visibility > 1  # visibility levels project the boxes into the cameras
        self.keys = LABEL_KEYS + (tuple(k for k in CAMERA_KEYS if k not in FRAME_KEYS) if rig_keys else ())
        self.frame_keys = tuple(k for k in CAMERA_KEYS if k in FRAME_KEYS) if cameras else ()
        self.cache_shards = cache_shards
        self._cache: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()
        self.epoch = 0

    def shard(self, k: int) -> dict[str, np.ndarray]:
        if k not in self._cache:
            self._cache[k] = load_shard(self.paths[k], self.keys)
            while len(self._cache) > self.cache_shards:
                self._cache.popitem(last=False)
        self._cache.move_to_end(k)
        return self._cache[k]

    def get(self, i: int, epoch: int) -> dict[str, torch.Tensor]:
        """Sample i with the augmentation draws of `epoch`."""
        k, present = self.locate(i)
        shard = self.shard(k)
        sample = build_labels(shard, present, self.grid, self.config.labels)
        if not self.convention.is_default:
            labels = self.config.labels
            sample["instance"] = counted_instances(shard, present, self.grid, labels, sample["track_ids"],
                                                   self.convention, lambda f: seen_by_pixels(shard, f, labels),
                                                   lambda f: self.visibility_levels(shard, f))  # fmt: skip
        if self.cameras:
            past = range(present - self.config.labels.past_frames + 1, present + 1)
            frames = load_shard(self.paths[k], self.frame_keys, frames=past)
            rng = np.random.default_rng([self.seed, epoch, i]) if self.augment else None
            images = camera_images(frames["images"], rng)
            T_in = images.shape[0]
            sample["images"] = images
            sample["intrinsics"] = np.repeat(shard["intrinsics"][None], T_in, 0).astype(np.float32)
            sample["cam2ego"] = np.repeat(shard["cam2ego"][None], T_in, 0).astype(np.float32)
            sample["depth"] = frames["depth"]  # float16 as stored (exact in float32: the depth loss converts it)
        return {key: torch.from_numpy(np.ascontiguousarray(v)) for key, v in sample.items()}

    def visibility_levels(self, shard: dict[str, np.ndarray], f: int) -> np.ndarray:
        """nuScenes' visibility level (1..4) of the boxes of frame f, from their pixels (simdata.visibility)."""
        cam = self.config.camera
        rig = CameraRig(shard["intrinsics"], shard["cam2ego"], cam.height_px, cam.width_px)
        sl = frame_slice(shard, f)
        boxes = transform_boxes(invert_pose(shard["ego_pose"][f]), shard["boxes"][sl])
        return visibility_level(visible_fraction(rig, boxes, shard["box_visible_px"][sl].astype(np.float64)))


# N(0, 3) pixel noise by table: the normal distribution's quantiles at the midpoints of 256 equal bins, indexed by
# one random byte per pixel: a fifth of the time of drawing normals, at `paper`'s 10 M pixels a sample
NOISE_LEVELS = np.array([NormalDist(0.0, 3.0).inv_cdf((k + 0.5) / 256) for k in range(256)], np.float32)


def camera_images(images: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
    """[T, 6, 3, h, w] uint8 images as a sample holds them: as given, or after the photometric augmentation drawn
    from `rng`, rounded back to uint8 (its pixel noise has a standard deviation of 3 levels, the rounding's 0.3)."""
    if rng is None:
        return images
    out = augment_images(images, rng)
    return np.rint(out, out=out).astype(np.uint8)


def augment_images(images: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Per-camera brightness and contrast jitter plus Gaussian pixel noise (NOISE_LEVELS): [T, 6, 3, h, w] uint8 in,
    float32 in 0..255 out."""
    N = images.shape[1]
    gain = rng.uniform(0.8, 1.2, size=(1, N, 1, 1, 1)).astype(np.float32)
    bias = rng.uniform(-20, 20, size=(1, N, 1, 1, 1)).astype(np.float32)
    mean = images.mean(axis=(2, 3, 4), keepdims=True, dtype=np.float32)
    out = images.astype(np.float32)
    out *= gain  # (x - mean) * gain + mean + bias, as x * gain + a per-camera offset
    out += mean * (1 - gain) + bias
    draws = np.frombuffer(rng.bytes(images.size), np.uint8).reshape(-1, images.shape[-1])
    out += cv2.LUT(draws, NOISE_LEVELS).reshape(images.shape)  # OpenCV's table lookup: a third of numpy's time
    return np.clip(out, 0.0, 255.0, out=out)


def collate(batch: list[dict[str, torch.Tensor]]) -> dict[str, Any]:
    """Stack fixed-shape keys into [B, ...]; ragged per-instance keys become lists of length B."""
    out: dict[str, Any] = {}
    for key in batch[0]:
        values = [b[key] for b in batch]
        out[key] = values if key in RAGGED_KEYS else torch.stack(values)
    return out


def to_device(batch: dict[str, Any], device: torch.device | str) -> dict[str, Any]:
    """A collated batch on `device` (its per-sample lists too)."""
    return {k: [x.to(device) for x in v] if isinstance(v, list) else v.to(device) for k, v in batch.items()}
