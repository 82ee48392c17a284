"""Speed check and example picture of the renderer on a hand-made highway scene (no simulator needed).

python -m benchmarks.render_speed [--picture out.png] [--frames 100]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from simdata.cameras import CameraRig, build_rig
from simdata.config import CLASSES, CameraConfig
from simdata.geometry import pose_matrix
from simdata.render.appearance import Appearance, sample_appearance
from simdata.render.renderer import RenderedFrame, Renderer
from simdata.scene import RoadGeometry

_SIZES = {"car": (4.6, 1.9, 1.5), "truck": (10.0, 2.5, 3.6), "bus": (12.0, 2.55, 3.2)}


def highway_scene(
    rng: np.random.Generator, n_boxes: int, lanes: int = 4, lane_w: float = 4.0
) -> tuple[RoadGeometry, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A straight lanes-wide road along world x (5 m quads over 2 km), dashed and solid markings, and
    n_boxes vehicles on the lanes within +-60 m of the ego. Returns road, ego_pose, boxes, ids, classes."""
    xs = np.arange(-1000.0, 1000.0, 5.0)
    quads, marks = [], []
    for lane in range(lanes):
        y0, y1 = lane * lane_w, (lane + 1) * lane_w
        quads += [[(x, y0), (x + 5, y0), (x + 5, y1), (x, y1)] for x in xs]
    for border in range(lanes + 1):
        y = border * lane_w
        if border in (0, lanes):
            marks += [[(x, y), (x + 5, y)] for x in xs]
        else:
            marks += [[(x, y), (x + 3, y)] for x in np.arange(-1000.0, 1000.0, 4.33)]
    road = RoadGeometry(np.array(quads), np.array(marks))
    ego_pose = pose_matrix(0.0, 1.5 * lane_w, 0.0)
    boxes, classes = [], []
    slots = [(x, lane) for x in np.arange(-60.0, 60.0, 13.0) for lane in range(lanes)]
    slots = [s for s in slots if not (abs(s[0]) < 8 and s[1] == 1)]  # keep clear of the ego
    for i in rng.permutation(len(slots))[:n_boxes]:
        x, lane = slots[i]
        cls = int(rng.choice(3, p=[0.8, 0.13, 0.07]))
        l, w, h = _SIZES[CLASSES[cls]]
        yaw = rng.normal(0.0, 0.05)
        boxes.append([x + rng.uniform(-2, 2), (lane + 0.5) * lane_w + rng.normal(0, 0.2), h / 2, l, w, h, yaw, 0, 0])
        classes.append(cls)
    return road, ego_pose, np.array(boxes).reshape(-1, 9), np.arange(1, len(boxes) + 1), np.array(classes, dtype=int)


def mosaic(frame: RenderedFrame, rig: CameraRig) -> np.ndarray:
    """(2 h, 3 w, 3) RGB picture: front row FL F FR, back row BL B BR."""
    views = frame.images.transpose(0, 2, 3, 1)
    return np.concatenate([np.concatenate(list(views[:3]), 1), np.concatenate(list(views[3:]), 1)], 0)


def time_render(h: int, w: int, n_boxes: int, frames: int, seed: int = 0) -> float:
    """Median ms per frame for all six views."""
    rig = build_rig(CameraConfig(height_px=h, width_px=w))
    renderer = Renderer(rig)
    rng = np.random.default_rng(seed)
    road, pose, boxes, ids, classes = highway_scene(rng, n_boxes)
    app = sample_appearance(rng)
    times = []
    for i in range(frames + 5):
        pose_i = pose_matrix(i * 0.7, pose[1, 3], 0.0)
        moved = boxes.copy()
        moved[:, 0] += i * 0.7
        t0 = time.perf_counter()
        renderer.render(road, pose_i, moved, ids, classes, app)
        if i >= 5:
            times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--picture", default="", help="also save an example mosaic (PNG) here")
    p.add_argument("--frames", type=int, default=100)
    args = p.parse_args(argv)
    cv2.setNumThreads(1)  # the generator runs one process per core
    print("median ms/frame (all six views) over 3 scenes; the spread is mostly other load on the machine")
    for h, w in ((48, 128), (96, 256), (256, 704)):
        for n in (5, 25):
            ms = [time_render(h, w, n, args.frames, seed) for seed in range(3)]
            print(f"{h}x{w} {n:2d} boxes: {np.median(ms):6.2f} (scenes: {', '.join(f'{m:.2f}' for m in ms)})")
    if args.picture:
        rig = build_rig(CameraConfig(height_px=96, width_px=256))
        road, pose, boxes, ids, classes = highway_scene(np.random.default_rng(1), 25)
        frame = Renderer(rig).render(road, pose, boxes, ids, classes, Appearance())
        cv2.imwrite(args.picture, cv2.cvtColor(mosaic(frame, rig), cv2.COLOR_RGB2BGR))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
