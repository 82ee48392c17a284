"""Loader speed: samples/s of one loader worker (images, labels, collation; random order) per preset.

    python -m benchmarks.loader_speed --preset small paper        # generates a few episodes of each first
    python -m benchmarks.loader_speed --data data/small            # an existing dataset

Rows per dataset, measured in the same run:
- "frames": how SimBEVDataset reads (only a sample's own camera frames, storage.FRAME_KEYS; uint8 images, which
  the model normalises on its device);
- "frames, augmented": the same with the photometric augmentation of the training split;
- "frames, float32": images normalised to float32 and depth in float32, in the loader, as samples held them
  before;
- "whole episode": also a float32 loader that inflates every frame of an episode's camera arrays to use three
  (what format version 1 made every loader do).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from simdata.config import preset as data_preset
from simdata.dataset import IMAGE_MEAN, IMAGE_STD, SimBEVDataset, collate
from simdata.generate import generate_dataset
from simdata.storage import load_shard


class Float32Dataset(SimBEVDataset):
    """Samples as they were before: images normalised to float32 (ImageNet mean and std) and depth in float32, in
    the loader."""

    def get(self, i: int, epoch: int):  # type: ignore[no-untyped-def]
        sample = super().get(i, epoch)
        images = sample["images"].numpy().astype(np.float32)
        images -= IMAGE_MEAN[:, None, None]
        images /= IMAGE_STD[:, None, None]
        return {**sample, "images": torch.from_numpy(images), "depth": sample["depth"].float()}


class WholeEpisodeDataset(Float32Dataset):
    """The version-1 read path: the camera arrays of the whole episode are decoded, then sliced."""

    def get(self, i: int, epoch: int):  # type: ignore[no-untyped-def]
        k, _ = self.index[i]
        load_shard(self.paths[k], self.frame_keys)  # every frame, thrown away
        return super().get(i, epoch)


ROWS = (("frames", SimBEVDataset, False), ("frames, augmented", SimBEVDataset, True),
        ("frames, float32", Float32Dataset, False), ("whole episode", WholeEpisodeDataset, False))  # fmt: skip


def samples_per_s(ds: SimBEVDataset, samples: int, batch_size: int, seed: int = 0) -> float:
    """One process (one worker's work): `samples` random samples, collated in batches."""
    order = np.random.default_rng(seed).permutation(len(ds))[:samples]
    ds[int(order[0])]  # warm-up: imports, first file open
    t0 = time.perf_counter()
    for start in range(0, len(order), batch_size):
        collate([ds[int(i)] for i in order[start : start + batch_size]])
    return len(order) / (time.perf_counter() - t0)


def make_dataset(name: str, root: Path, episodes: int) -> Path:
    cfg = dataclasses.replace(data_preset(name), episodes=episodes, val_fraction=0.0, test_fraction=0.0)
    out = root / name
    generate_dataset(cfg, out, workers=1, preset=name, progress=True)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", nargs="*", default=["small", "paper"], help="generate a few episodes of each")
    p.add_argument("--data", type=Path, action="append", default=[], help="measure an existing dataset instead")
    p.add_argument("--episodes", type=int, default=12, help="episodes generated per preset (more than the cache's 8)")
    p.add_argument("--samples", type=int, default=48)
    p.add_argument("--batch-size", type=int, default=4)
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        datasets = args.data or [make_dataset(name, Path(tmp), args.episodes) for name in args.preset]
        print("| dataset | images | read | samples/s per worker | ms per sample |\n|---|---|---|---|---|")
        for root in datasets:
            for path in SimBEVDataset(root, "train", verify=False).paths:  # into the OS file cache, so that the
                path.read_bytes()  # first row does not pay for the disk the later rows find cached
            for label, cls, augment in ROWS:
                ds = cls(root, "train", verify=False, augment=augment)
                rate = samples_per_s(ds, args.samples, args.batch_size)
                cam = ds.config.camera
                print(f"| {root.name} | 6 x {cam.height_px} x {cam.width_px} | {label} | {rate:.1f} | "
                      f"{1e3 / rate:.0f} |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
