"""Dataset card: what a generated dataset holds, per scenario, as markdown.

    python -m benchmarks.dataset_card DIR [--out CARD.md]

Counts come from the shards' boxes and poses (no images are decoded): episodes, frames, vehicles of each
class, vehicles per frame inside the BEV, targets per sample (visible at t = 0), speeds, and how much the
vehicles turn over a sample's 2 s future.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from simdata.config import CLASSES, DatasetConfig, from_dict
from simdata.geometry import VX, VY, YAW, X, Y, invert_pose, transform_boxes, wrap_angle
from simdata.sample import LABEL_KEYS, frame_slice
from simdata.storage import episode_path, load_shard, read_manifest, write_text_atomic


def episode_stats(shard: dict[str, np.ndarray], cfg: DatasetConfig) -> dict[str, list[float]]:
    g = cfg.grid
    out: dict[str, list[float]] = defaultdict(list)
    yaw_by_track: dict[int, dict[int, float]] = defaultdict(dict)
    for f in range(len(shard["ego_pose"])):
        sl = frame_slice(shard, f)
        boxes = transform_boxes(invert_pose(shard["ego_pose"][f]), shard["boxes"][sl])
        inside = (boxes[:, X] >= g.x_min_m) & (boxes[:, X] < g.x_max_m) & (boxes[:, Y] >= g.y_min_m)
        inside &= boxes[:, Y] < g.y_max_m
        out["in_bev"].append(float(inside.sum()))
        out["targets"].append(float((inside & (shard["box_visible_px"][sl] >= cfg.labels.min_visible_pixels)).sum()))
        out["speed"].extend(np.hypot(shard["boxes"][sl][inside, VX], shard["boxes"][sl][inside, VY]).tolist())
        for k, yaw in zip(shard["box_track_id"][sl], shard["boxes"][sl][:, YAW]):
            yaw_by_track[int(k)][f] = float(yaw)
    horizon = cfg.labels.future_frames
    for frames in yaw_by_track.values():
        for f, yaw in frames.items():
            if f + horizon in frames:
                out["turn_deg"].append(abs(np.rad2deg(float(wrap_angle(frames[f + horizon] - yaw)))))
    ego_yaw = np.arctan2(shard["ego_pose"][:, 1, 0], shard["ego_pose"][:, 0, 0])
    out["ego_turn_deg"].append(float(np.rad2deg(np.abs(wrap_angle(np.diff(ego_yaw))).sum())))
    step = np.linalg.norm(np.diff(shard["ego_pose"][:, :2, 3], axis=0), axis=1) / cfg.sim.keyframe_s
    out["ego_speed"].extend(step.tolist())
    return out


def card(root: Path) -> str:
    manifest = read_manifest(root)
    cfg = from_dict(DatasetConfig, manifest["config"])
    per: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    tracks: dict[str, set[tuple[int, int]]] = defaultdict(set)
    counts: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for r in manifest["episodes"]:
        shard = load_shard(episode_path(root, r), LABEL_KEYS)
        s = r["scenario"]
        for key, values in episode_stats(shard, cfg).items():
            per[s][key].extend(values)
            per["all"][key].extend(values)
        for name in (s, "all"):
            counts[name]["episodes"] += 1
            counts[name]["frames"] += r["frames"]
            counts[name]["samples"] += max(0, r["frames"] - cfg.labels.past_frames - cfg.labels.future_frames + 1)
            counts[name][r["end_reason"]] += 1
            for k, c in set(zip(shard["box_track_id"].tolist(), shard["box_class"].tolist())):
                tracks[name].add((r["index"], k))
                counts[name][CLASSES[c]] += 1
    c = manifest["counts"]
    lines = [
        f"Dataset `{root}`: preset `{manifest.get('preset')}`, base seed {manifest['base_seed']}, "
        f"{c['episodes']} episodes, {c['frames']} frames, samples {c['samples']}, {c['bytes'] / 2**20:.0f} MiB; "
        f"images {cfg.camera.height_px} x {cfg.camera.width_px}, grid {cfg.grid.resolution_m} m.",
        "",
        "| scenario | episodes | frames | samples | ended by crash / off-road | vehicles (car / truck / bus) "
        "| vehicles in BEV per frame | targets per sample | speed m/s (mean, p90) | turn over 2 s, deg (p50, p90) "
        "| ego turn per episode, deg |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in sorted(per, key=lambda n: (n == "all", n)):
        st, n = per[name], counts[name]

        def q(key: str, p: float, st: dict[str, list[float]] = st) -> float:
            return float(np.percentile(st[key], p)) if st[key] else 0.0

        lines.append(
            f"| {'**all**' if name == 'all' else name} | {n['episodes']} | {n['frames']} | {n['samples']} | "
            f"{n['ego_crashed']} / {n['ego_offroad']} | {n['car']} / {n['truck']} / {n['bus']} | "
            f"{np.mean(st['in_bev']):.1f} | {np.mean(st['targets']):.1f} | "
            f"{np.mean(st['speed']):.1f}, {q('speed', 90):.1f} | {q('turn_deg', 50):.1f}, {q('turn_deg', 90):.1f} | "
            f"{np.mean(st['ego_turn_deg']):.0f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir", type=Path)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    text = card(args.dir)
    print(text)
    if args.out:
        write_text_atomic(args.out, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
