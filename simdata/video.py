"""Videos: frames written as MP4 through OpenCV, or as an animated GIF where OpenCV has no MP4 encoder; and the
episode video of `fiptr show --episode N --video OUT.mp4`: every keyframe drawn as `fiptr show` draws a sample,
with colours that follow each vehicle for the whole episode.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from simdata.show import id_colours, sample_picture
from simdata.storage import DatasetError, write_bytes_atomic

DEFAULT_FPS = 1.0  # half the 2 Hz keyframe rate: a car's motion is easier to follow slowed down


def write_video(path: Path, frames: Iterable[np.ndarray], fps: float) -> Path:
    """Write RGB frames [h, w, 3] uint8 (all of one size; odd sides are padded to even) to `path`.

    A `.mp4` path gets MP4 (mpeg4, which OpenCV's wheels encode); if OpenCV cannot open that encoder here, or the
    path ends in `.gif`, an animated GIF is written instead, at `path` with the suffix `.gif`. The file appears
    whole or not at all (a temporary name, then a rename). Returns the path written.
    """
    path = Path(path)
    frames = [_even(f) for f in frames]
    if not frames:
        raise ValueError(f"{path}: a video needs at least one frame")
    if len({f.shape for f in frames}) != 1:
        raise ValueError(f"{path}: the frames differ in size: {sorted({f.shape for f in frames})}")
    if fps <= 0:
        raise ValueError(f"--fps must be > 0, got {fps}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".mp4" and _write_mp4(path, frames, fps):
        return path
    gif = path.with_suffix(".gif")
    _write_gif(gif, frames, fps)
    return gif


def _even(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0))) if h % 2 or w % 2 else frame


def _write_mp4(path: Path, frames: list[np.ndarray], fps: float) -> bool:
    """False (and no file) where OpenCV has no MP4 encoder."""
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")  # the container is chosen by suffix
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*"mp4v"), fps, (w, h))
    try:
        if not writer.isOpened():
            return False
        for frame in frames:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        writer.release()
        if not tmp.exists() or tmp.stat().st_size == 0:
            return False
        os.replace(tmp, path)
        return True
    finally:
        writer.release()
        tmp.unlink(missing_ok=True)


def _write_gif(path: Path, frames: list[np.ndarray], fps: float) -> None:
    if not hasattr(cv2, "imencodeanimation"):
        raise OSError(f"{path}: this OpenCV ({cv2.__version__}) has neither an MP4 encoder nor GIF writing (>= 4.11)")
    animation = cv2.Animation()
    animation.frames = [cv2.cvtColor(f, cv2.COLOR_RGB2BGR) for f in frames]
    animation.durations = [round(1000 / fps)] * len(frames)
    ok, data = cv2.imencodeanimation(".gif", animation)
    if not ok:
        raise OSError(f"{path}: GIF encoding failed")
    write_bytes_atomic(path, np.asarray(data).tobytes())


def track_colours(track_ids: np.ndarray) -> np.ndarray:
    """[N + 1, 3] uint8: row 0 black, row i the colour of the vehicle with track id track_ids[i - 1], the same
    in every frame (instance ids are renumbered per frame; track ids are the episode's)."""
    table = id_colours(int(track_ids.max()) + 1 if len(track_ids) else 0)
    return table[np.concatenate([[0], np.asarray(track_ids, dtype=np.int64) + 1])]


def episode_pictures(root: Path, episode: int, *, progress: bool = True) -> Iterator[np.ndarray]:
    """One picture per keyframe of episode `episode` (its manifest index): the six cameras, the BEV instances in
    track colours with boxes and velocity arrows, and the backward flow, in that frame's own ego frame. The last
    keyframe is left out: its labels need the frame after it (simdata.sample.build_labels)."""
    from simdata.dataset import SimBEVDataset
    from simdata.sample import build_labels
    from simdata.storage import load_shard, read_manifest

    root = Path(root)
    records = read_manifest(root)["episodes"]
    found = [r for r in records if r["index"] == episode]
    if not found:
        have = sorted(r["index"] for r in records)
        span = f"indices {have[0]}..{have[-1]}" if have else "none"
        raise DatasetError(f"--episode {episode}: {root} has no such episode (its {len(have)} episodes: {span})")
    record = found[0]
    ds = SimBEVDataset(root, record["split"], cameras=False, verify=False)
    k = [r["index"] for r in ds.records].index(episode)
    shard, grid = ds.shard(k), ds.grid
    labels_cfg = dataclasses.replace(ds.config.labels, past_frames=1, future_frames=1)
    dt = ds.config.sim.keyframe_s
    for f in tqdm(range(record["frames"] - 1), desc="video", unit="frame", disable=not progress):
        labels = build_labels(shard, f, grid, labels_cfg)
        sample = {**labels, "instance": labels["instance"][:1]}  # the present only: the video shows the motion
        images = load_shard(ds.paths[k], ("images",), frames=[f])["images"][0]
        title = (f"episode {episode} ({record['scenario']}), frame {f} / {record['frames'] - 1}, t = {f * dt:.1f} s, "
                 f"{len(labels['track_ids'])} vehicles")  # fmt: skip
        yield sample_picture(images, sample, grid, title, colours=track_colours(labels["track_ids"]))


def write_episode_video(root: Path, episode: int, out: Path, *, fps: float = DEFAULT_FPS,
                        progress: bool = True) -> Path:  # fmt: skip
    """`fiptr show DATA --episode N --video OUT.mp4`; returns the file written (a GIF where MP4 cannot be)."""
    return write_video(out, episode_pictures(root, episode, progress=progress), fps)
