"""Pictures of a sample, to check the labels by eye: the six cameras at t = 0, the BEV instances with the
future frames faded over the present, and the backward flow with the present boxes.

BEV panels are drawn forward-up, left-left (the array's rows run along y, columns along x).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from simdata.cameras import CAMERA_NAMES
from simdata.geometry import VX, VY, YAW, BEVGrid, box_corners
from simdata.storage import write_bytes_atomic

BACKGROUND = np.array([28, 28, 32], dtype=np.uint8)
DRIVABLE = np.array([70, 70, 76], dtype=np.uint8)


def id_colours(n: int) -> np.ndarray:
    """[n + 1, 3] uint8 RGB, 0 black, then well-spread hues (golden-angle steps)."""
    hsv = np.zeros((1, n + 1, 3), dtype=np.uint8)
    hsv[0, 1:, 0] = (np.arange(1, n + 1) * 137.508 / 2) % 180
    hsv[0, 1:, 1:] = (200, 255)
    out = np.asarray(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB))[0]
    out[0] = 0
    return out


def forward_up(bev: np.ndarray) -> np.ndarray:
    """[H, W, ...] BEV array (rows y, cols x) -> display [W, H, ...] with +x up and +y left."""
    return np.ascontiguousarray(np.swapaxes(bev[::-1, ::-1], 0, 1))


def _to_display(grid: BEVGrid, xy: np.ndarray, scale: float) -> np.ndarray:
    """Ego (x, y) [..., 2] -> display pixel (u, v) of a forward-up panel scaled by `scale`."""
    u = (grid.y_max_m - xy[..., 1]) / grid.resolution_m * scale
    v = (grid.x_max_m - xy[..., 0]) / grid.resolution_m * scale
    return np.stack([u, v], axis=-1)


def draw_instances(sample: dict[str, Any], grid: BEVGrid, size_px: int = 400,
                   colours: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """Drivable area, future instances (t = T..1) faded, the present instances on top, boxes with velocity
    arrows; [size, size, 3] RGB. `colours` [N + 1, 3] colours instance id i (default: well-spread hues by id)."""
    inst = np.asarray(sample["instance"])  # (T, H, W)
    if colours is None:
        colours = id_colours(int(inst.max()) if inst.size else 0)
    img = np.where(np.asarray(sample["drivable"])[..., None], DRIVABLE, BACKGROUND).astype(np.float32)
    T = len(inst)
    for t in range(T - 1, -1, -1):
        alpha = 1.0 if t == 0 else 0.55 * (1.0 - (t - 1) / T)
        fg = inst[t] > 0
        img[fg] = (1 - alpha) * img[fg] + alpha * colours[inst[t][fg]]
    scale = size_px / max(grid.H, grid.W)
    out = cv2.resize(forward_up(img.astype(np.uint8)), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    _draw_boxes(out, sample, grid, scale)
    _label(out, f"instances t=0 (solid), t=1..{T - 1} (faded)" if T > 1 else "instances, velocity (1 s)")
    return out


def draw_flow(sample: dict[str, Any], grid: BEVGrid, size_px: int = 400, t: int = 0) -> np.ndarray:
    """Backward flow at frame t as arrows (cell -> where that point was at t - 1) over the instance mask."""
    flow = np.asarray(sample["flow"])[t]  # (2, H, W) cells
    mask = np.asarray(sample["flow_mask"])[t]
    base = np.where(np.asarray(sample["drivable"])[..., None], DRIVABLE, BACKGROUND).copy()
    base[mask] = (200, 200, 200)
    scale = size_px / max(grid.H, grid.W)
    out = cv2.resize(forward_up(base), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    rows, cols = np.nonzero(mask)
    step = max(1, int(round(2.0 / grid.resolution_m)))  # about one arrow per 2 m
    keep = (rows % step == 0) & (cols % step == 0)
    start = grid.cell_to_ego(np.stack([cols[keep], rows[keep]], -1))
    end = grid.cell_to_ego(
        np.stack([cols[keep] + flow[0, rows[keep], cols[keep]], rows[keep] + flow[1, rows[keep], cols[keep]]], -1)
    )
    for a, b in zip(_to_display(grid, start, scale), _to_display(grid, end, scale)):
        cv2.arrowedLine(
            out,
            tuple(int(v) for v in a),
            tuple(int(v) for v in b),
            (255, 80, 40),
            1,
            cv2.LINE_AA,
            tipLength=0.3,
        )
    _label(out, f"backward flow t={t} (to t={t - 1})")
    return out


def _draw_boxes(img: np.ndarray, sample: dict[str, Any], grid: BEVGrid, scale: float) -> None:
    boxes = np.asarray(sample["boxes"], dtype=np.float64)
    if len(boxes) == 0:
        return
    for box, corners in zip(boxes, box_corners(boxes)):
        pts = np.round(_to_display(grid, corners, scale)).astype(np.int32)
        cv2.polylines(img, [pts], True, (255, 255, 255), 1, cv2.LINE_AA)
        nose = box[:2] + 0.5 * box[3] * np.array([np.cos(box[YAW]), np.sin(box[YAW])])
        a, b = _to_display(grid, np.stack([box[:2], nose]), scale)
        cv2.line(img, tuple(int(v) for v in a), tuple(int(v) for v in b), (255, 255, 255), 1, cv2.LINE_AA)
        if np.isfinite(box[[VX, VY]]).all() and np.hypot(box[VX], box[VY]) > 0.5:  # where it is in 1 s
            a, b = _to_display(grid, np.stack([box[:2], box[:2] + box[[VX, VY]]]), scale)
            cv2.arrowedLine(img, tuple(int(v) for v in a), tuple(int(v) for v in b), (255, 220, 0), 1, cv2.LINE_AA,
                            tipLength=0.25)  # fmt: skip
    ego = np.round(_to_display(grid, np.array([[2.3, 1.0], [-2.3, 1.0], [-2.3, -1.0], [2.3, -1.0]]), scale))
    cv2.fillConvexPoly(img, ego.astype(np.int32), (255, 255, 0), cv2.LINE_AA)


def _label(img: np.ndarray, text: str, scale: float = 0.42) -> None:
    cv2.putText(img, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 2, cv2.LINE_AA)
    cv2.putText(img, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)


def camera_mosaic(images: np.ndarray, width_px: int) -> np.ndarray:
    """[6, 3, h, w] uint8 -> two rows of three labelled views, [rows, width_px, 3] RGB."""
    views = []
    for name, im in zip(CAMERA_NAMES, images):
        view = np.ascontiguousarray(im.transpose(1, 2, 0))
        w = width_px // 3
        view = cv2.resize(view, (w, int(round(view.shape[0] * w / view.shape[1]))), interpolation=cv2.INTER_AREA)
        _label(view, name.replace("CAM_", ""), 0.35)
        views.append(view)
    return np.vstack([np.hstack(views[:3]), np.hstack(views[3:])])


def sample_picture(images: np.ndarray | None, sample: dict[str, Any], grid: BEVGrid, title: str = "",
                   colours: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """The whole picture: cameras on top (when given), the two BEV panels below; [*, *, 3] RGB uint8."""
    size = 400
    bev = np.hstack(
        [
            draw_instances(sample, grid, size, colours),
            np.full((size, 4, 3), 255, np.uint8),
            draw_flow(sample, grid, size),
        ]
    )
    parts = []
    if images is not None:
        parts.append(camera_mosaic(images, bev.shape[1]))
    parts.append(bev)
    width = max(p.shape[1] for p in parts)
    parts = [np.pad(p, ((0, 0), (0, width - p.shape[1]), (0, 0))) for p in parts]
    pic = np.vstack(parts)
    if title:
        bar = np.full((22, width, 3), 255, np.uint8)
        cv2.putText(bar, title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        pic = np.vstack([bar, pic])
    return pic


def write_png(path: Path, rgb: np.ndarray) -> None:
    """Write an RGB picture atomically (temporary name, then rename)."""
    path = Path(path)
    ok, data = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, data.tobytes())


def show_sample(root: Path, index: int, out: Path, split: str = "train") -> Path:
    """Draw sample `index` of `split` of the dataset at `root` into the PNG `out`."""
    from simdata.dataset import SimBEVDataset

    ds = SimBEVDataset(root, split, cameras=False, verify=False)
    if not 0 <= index < len(ds):
        raise IndexError(f"--index {index}: split {split!r} of {root} has {len(ds)} samples (0..{len(ds) - 1})")
    sample = {k: v.numpy() for k, v in ds[index].items()}
    record, present = ds.window(index)
    from simdata.storage import episode_path, load_shard

    images = load_shard(episode_path(Path(root), record), ("images",), frames=[present])["images"][0]
    n = len(sample["instance_ids"])
    title = f"{split} #{index}: episode {record['index']} ({record['scenario']}), frame {present}, {n} instances"
    write_png(out, sample_picture(images, sample, ds.grid, title))
    return Path(out)
