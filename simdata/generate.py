"""Dataset generation: plan the episodes, simulate and render each into a shard (in worker processes),
and write the manifest last, so a folder with a manifest always holds a whole dataset. Resume, job-array
shards and their merge: simdata.shards.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable, Mapping
from concurrent.futures import as_completed
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from simdata.blas import generation_core, must_spawn, pinned_pool
from simdata.cameras import build_rig
from simdata.config import SCENARIOS, CameraConfig, DatasetConfig, to_dict
from simdata.lock import SETUP_LOCK, folder_lock
from simdata.scene import EpisodeTrace
from simdata.shards import (
    Shard,
    finished_record,
    generation_lock,
    merge_shards,
    prepare_folder,
    remove_bookkeeping,
    write_record,
    write_shard_manifest,
)
from simdata.storage import (
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST,
    EpisodeRecord,
    Manifest,
    write_json_atomic,
    write_shard,
)

EPISODE_DIR = "episodes"


@dataclass(frozen=True)
class EpisodeSpec:
    index: int
    seed: int
    scenario: str
    split: str

    @property
    def file(self) -> str:
        return f"{EPISODE_DIR}/ep{self.index:06d}.npz"


def scenario_sequence(weights: dict[str, float], n: int) -> list[str]:
    """Scenario of each episode by smooth weighted round-robin: any prefix follows the weights closely,
    so even a tiny dataset mixes scenarios, and episode i's scenario depends only on (weights, i)."""
    names = [s for s in SCENARIOS if weights.get(s, 0.0) > 0]
    w = np.array([weights[s] for s in names], dtype=np.float64)
    current = np.zeros_like(w)
    out = []
    for _ in range(n):
        current += w
        k = int(np.argmax(current))
        current[k] -= w.sum()
        out.append(names[k])
    return out


def assign_splits(scenarios: list[str], cfg: DatasetConfig) -> list[str]:
    """Splits by episode, stratified by scenario: sort episodes by (scenario, seeded key) and hold out
    evenly spaced positions of that order for val and test."""
    n = len(scenarios)

    def count(frac: float) -> int:
        return 0 if frac <= 0 or n < 3 else max(1, int(round(n * frac)))

    n_val, n_test = count(cfg.val_fraction), count(cfg.test_fraction)
    key = np.random.default_rng(cfg.seed).random(n)
    order = sorted(range(n), key=lambda i: (SCENARIOS.index(scenarios[i]), key[i]))
    held = ["test", "val"] * min(n_val, n_test) + ["test"] * (n_test - n_val) + ["val"] * (n_val - n_test)
    splits = ["train"] * n
    for k, split in enumerate(held):
        splits[order[int((k + 0.5) * n / len(held))]] = split
    return splits


def plan_episodes(cfg: DatasetConfig) -> list[EpisodeSpec]:
    scenarios = scenario_sequence(cfg.sim.scenario_weights, cfg.episodes)
    splits = assign_splits(scenarios, cfg)
    return [EpisodeSpec(i, cfg.seed + i, scenarios[i], splits[i]) for i in range(cfg.episodes)]


def visible_pixels(camera_instance: np.ndarray, track_ids: np.ndarray) -> np.ndarray:
    """Per track id [N], the most pixels any one camera shows of it; camera_instance is [6, h, w]."""
    if len(track_ids) == 0:
        return np.zeros(0, dtype=np.int32)
    size = int(max(camera_instance.max(), track_ids.max())) + 1
    counts = np.stack([np.bincount(cam.ravel(), minlength=size) for cam in camera_instance])  # (6, size)
    return counts.max(axis=0)[track_ids].astype(np.int32)


_RENDERERS: dict[CameraConfig, Any] = {}


def renderer_for(camera: CameraConfig) -> Any:
    """One Renderer per camera config and process: its per-pixel maps cost ~35 ms to build."""
    from simdata.render import Renderer

    if camera not in _RENDERERS:
        _RENDERERS[camera] = Renderer(build_rig(camera))
    return _RENDERERS[camera]


def simulate_and_render(cfg: DatasetConfig, spec: EpisodeSpec) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """One episode as shard arrays, and seconds spent simulating and rendering."""
    from simdata.render import sample_appearance
    from simdata.sim import simulate_episode

    t0 = time.perf_counter()
    trace: EpisodeTrace = simulate_episode(cfg.sim, spec.scenario, spec.seed)
    t1 = time.perf_counter()
    renderer = renderer_for(cfg.camera)
    rig = renderer.rig
    appearance = sample_appearance(np.random.default_rng([spec.seed, 1]))
    images, depth, cam_inst, visible = [], [], [], []
    for fr in trace.frames:
        out = renderer.render(trace.road, fr.ego_pose, fr.boxes, fr.track_ids, fr.classes, appearance)
        images.append(out.images)
        depth.append(out.depth.astype(np.float16))
        cam_inst.append(out.instance)
        visible.append(visible_pixels(out.instance, fr.track_ids))
    t2 = time.perf_counter()
    offsets = np.cumsum([0] + [len(fr.track_ids) for fr in trace.frames]).astype(np.int64)

    def cat(arrays: list[np.ndarray], shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        return np.concatenate(arrays).astype(dtype) if arrays else np.zeros(shape, dtype)

    arrays = {
        "images": np.stack(images),
        "depth": np.stack(depth),
        "camera_instance": np.stack(cam_inst).astype(np.uint16),
        "intrinsics": rig.K,
        "cam2ego": rig.cam2ego,
        "ego_pose": np.stack([fr.ego_pose for fr in trace.frames]),
        "boxes": cat([fr.boxes for fr in trace.frames], (0, 9), np.float64),
        "box_track_id": cat([fr.track_ids for fr in trace.frames], (0,), np.int64),
        "box_class": cat([fr.classes for fr in trace.frames], (0,), np.int64),
        "box_visible_px": cat(visible, (0,), np.int32),
        "frame_offsets": offsets,
        "road_quads": trace.road.quads.astype(np.float64),
        "road_markings": trace.road.markings.astype(np.float64),
        "scenario": np.array(spec.scenario),
        "seed": np.array(spec.seed, dtype=np.int64),
        "end_reason": np.array(trace.end_reason),
    }
    return arrays, {"simulate_s": t1 - t0, "render_s": t2 - t1}


EpisodeJob = tuple[DatasetConfig, EpisodeSpec, str]  # the config, the episode, the dataset folder
EpisodeResult = tuple[EpisodeRecord, dict[str, float]]  # its record, and timings


def _write_episode(job: EpisodeJob) -> EpisodeResult:
    cfg, spec, root = job
    arrays, timing = simulate_and_render(cfg, spec)
    path = Path(root) / spec.file
    digest = write_shard(path, arrays)
    return {
        "index": spec.index,
        "seed": spec.seed,
        "scenario": spec.scenario,
        "split": spec.split,
        "file": spec.file,
        "sha256": digest,
        "bytes": path.stat().st_size,
        "frames": int(len(arrays["ego_pose"])),
        "boxes": int(len(arrays["boxes"])),
        "end_reason": str(arrays["end_reason"]),
    }, timing


def run_episodes(jobs: list[EpisodeJob], workers: int, collect: Callable[[EpisodeResult], None]) -> None:
    """Make each job's shard, handing each result to `collect` as it comes: here where one worker is asked for and
    this process runs the pinned BLAS kernels already (or none can be pinned), else in spawned worker processes
    (simdata.blas.pinned_pool)."""
    if (workers <= 1 or len(jobs) <= 1) and not must_spawn("generate_dataset"):
        for job in jobs:
            collect(_write_episode(job))
        return
    if not jobs:
        return
    with pinned_pool(max(1, min(workers, len(jobs))), "generate_dataset") as pool:
        futures = [pool.submit(_write_episode, job) for job in jobs]
        try:
            for future in as_completed(futures):
                collect(future.result())
        finally:
            for future in futures:
                future.cancel()


def package_versions() -> dict[str, str]:
    """What made the bytes (the manifest's `versions`): the packages, and the BLAS kernels (simdata.blas)."""
    out = {"python": platform.python_version(), "openblas_core": generation_core()}
    for pkg in ("fiptr", "highway-env", "gymnasium", "numpy", "opencv-python-headless"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "unknown"
    return out


def generate_dataset(cfg: DatasetConfig, out: Path, *, workers: int = 1, preset: str | None = None,
                     progress: bool = True, shard: Shard | None = None) -> Mapping[str, Any]:  # fmt: skip
    """Generate the episodes of `cfg` (those of `shard`) into `out`; return the manifest (a shard manifest
    for one of several shards).

    `out` must be new, empty, or an unfinished generation of the same config: then the episodes already on
    disk whose checksums match their records are kept and only the rest are made (simdata.shards).
    """
    out, shard = Path(out), shard or Shard()
    with generation_lock(out, shard):
        return _generate(cfg, out, workers=workers, preset=preset, progress=progress, shard=shard)


def _generate(cfg: DatasetConfig, out: Path, *, workers: int, preset: str | None, progress: bool,
              shard: Shard) -> Mapping[str, Any]:  # fmt: skip
    with folder_lock(out, name=SETUP_LOCK, wait=True):  # one job at a time decides whether the folder is new
        resumed = prepare_folder(out, cfg, preset)
    specs = [s for s in plan_episodes(cfg) if shard.holds(s.index)]
    records: list[EpisodeRecord] = []
    todo = []
    for spec in specs:
        rec = finished_record(out, spec.file) if resumed else None
        if rec is None:
            todo.append((cfg, spec, str(out)))
        else:
            records.append(rec)
    if resumed and progress:
        print(f"resuming {out}: {len(records)} of {len(specs)} episodes already done and verified")
    start = time.perf_counter()
    bar = tqdm(total=len(specs), initial=len(records), unit="ep", desc="generate", disable=not progress,
               dynamic_ncols=True)  # fmt: skip
    frames = 0

    def collect(result: EpisodeResult) -> None:
        nonlocal frames
        rec, _ = result
        write_record(out, rec)  # after the shard: a record always names a whole file
        records.append(rec)
        frames += rec["frames"]
        bar.set_postfix(frames=frames, fps=f"{frames / (time.perf_counter() - start):.1f}")
        bar.update()

    run_episodes(todo, workers, collect)
    bar.close()
    records.sort(key=lambda r: r["index"])
    if shard.count > 1:
        return write_shard_manifest(out, shard, cfg, preset, records)
    return finish_dataset(out, cfg, records, preset=preset)


def finish_dataset(out: Path, cfg: DatasetConfig, records: list[EpisodeRecord], *, preset: str | None) -> Manifest:
    """Write manifest.json (last: it marks the folder as a whole dataset), then drop the bookkeeping."""
    manifest = make_manifest(cfg, records, preset=preset)
    write_json_atomic(Path(out) / MANIFEST, manifest)
    remove_bookkeeping(out, records)
    return manifest


def merge_dataset(out: Path, sources: list[Path]) -> Manifest:
    """`fiptr merge`: the shard manifests of `sources` (folders of `fiptr generate --shard i/N`) joined into
    the dataset `out` (which may be one of them); returns its manifest."""
    out = Path(out)
    if (out / MANIFEST).exists():
        raise FileExistsError(f"--out {out}: holds a dataset (manifest.json) already")
    with folder_lock(out):  # the shards' jobs must be done: a job still writing into `out` holds it shared
        cfg, preset, records = merge_shards(out, sources)
        return finish_dataset(out, cfg, records, preset=preset)


def make_manifest(cfg: DatasetConfig, records: list[EpisodeRecord], *, preset: str | None) -> Manifest:
    """The manifest holds no timings or paths, so the same seed and config give the same bytes."""
    from simdata.sample import window_presents

    samples = {s: 0 for s in ("train", "val", "test")}
    for r in records:
        samples[r["split"]] += len(window_presents(r["frames"], cfg.labels))
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "preset": preset,
        "base_seed": cfg.seed,
        "config": to_dict(cfg),
        "versions": package_versions(),
        "counts": {
            "episodes": len(records),
            "frames": sum(r["frames"] for r in records),
            "boxes": sum(r["boxes"] for r in records),
            "samples": samples,
            "bytes": sum(r["bytes"] for r in records),
        },
        "episodes": records,
    }
