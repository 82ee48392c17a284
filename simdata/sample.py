"""Cutting a training sample out of an episode shard: the window of frames and its labels in the present frame.

Target rule (nuScenes drops boxes that no camera sees): the instances of a sample are the vehicles that
exist at t = 0, whose box centre lies inside the BEV range, and of which some camera shows at least
`min_visible_pixels` pixels at t = 0. Their ids are renumbered 1..N in track-id order and keep that number
in every frame; vehicles that appear only later (newborns) are not targets. An instance that left the
simulation before t has NaN future boxes and no cells at t. The oracle input `past_instance` shows the
same instances at t = -2..0.
"""

from __future__ import annotations

import numpy as np

from simdata.config import LabelConfig
from simdata.geometry import BEVGrid, X, Y, invert_pose, transform_boxes
from simdata.labels import backward_flow, rasterise_drivable, rasterise_instances

# Arrays a shard holds (see simdata.storage and simdata.generate), and those that labels need.
LABEL_KEYS = (
    "ego_pose",
    "boxes",
    "box_track_id",
    "box_class",
    "box_visible_px",
    "frame_offsets",
    "road_quads",
)
CAMERA_KEYS = ("images", "depth", "intrinsics", "cam2ego")


def window_presents(n_frames: int, cfg: LabelConfig) -> range:
    """Frame indices that can be the present frame t = 0 of a full window."""
    return range(cfg.past_frames - 1, n_frames - cfg.future_frames)


def frame_slice(shard: dict[str, np.ndarray], f: int) -> slice:
    off = shard["frame_offsets"]
    return slice(int(off[f]), int(off[f + 1]))


def select_targets(shard: dict[str, np.ndarray], present: int, grid: BEVGrid, seen: np.ndarray) -> np.ndarray:
    """Track ids [N] (sorted) of the sample's instances: the boxes of frame `present` whose centre lies inside the
    BEV range and that `seen` [boxes of that frame] (bool) keeps, by the target rule above or a reader's own."""
    sl = frame_slice(shard, present)
    boxes = transform_boxes(invert_pose(shard["ego_pose"][present]), shard["boxes"][sl])
    return np.sort(shard["box_track_id"][sl][inside_range(grid, boxes) & seen])


def inside_range(grid: BEVGrid, boxes: np.ndarray) -> np.ndarray:
    """[N] True where the centre of a [N, 9] box (in the grid's frame) lies inside the BEV range."""
    x, y = boxes[:, X], boxes[:, Y]
    return (x >= grid.x_min_m) & (x < grid.x_max_m) & (y >= grid.y_min_m) & (y < grid.y_max_m)


def seen_by_pixels(shard: dict[str, np.ndarray], present: int, cfg: LabelConfig) -> np.ndarray:
    """The visible-pixel rule: [boxes of frame `present`] True where some camera shows min_visible_pixels."""
    return shard["box_visible_px"][frame_slice(shard, present)] >= cfg.min_visible_pixels


def aligned_boxes(shard: dict[str, np.ndarray], f: int, tracks: np.ndarray, world_to_ego: np.ndarray) -> np.ndarray:
    """Boxes [N, 9] of `tracks` at frame f in the present ego frame; NaN rows where a track is absent."""
    out = np.full((len(tracks), 9), np.nan)
    if f < 0 or f >= len(shard["ego_pose"]):
        return out
    sl = frame_slice(shard, f)
    row_of = {int(k): i for i, k in enumerate(shard["box_track_id"][sl])}
    rows = np.array([row_of.get(int(k), -1) for k in tracks], dtype=np.int64)
    found = rows >= 0
    if found.any():
        out[found] = transform_boxes(world_to_ego, shard["boxes"][sl][rows[found]])
    return out


def build_labels(shard: dict[str, np.ndarray], present: int, grid: BEVGrid, cfg: LabelConfig) -> dict[str, np.ndarray]:
    """Labels of the window around `present` (numpy; shapes as DESIGN.md's sample table, without a batch)."""
    tracks = select_targets(shard, present, grid, seen_by_pixels(shard, present, cfg))
    labels = window_labels(shard, present, grid, cfg, tracks)
    labels["drivable"] = rasterise_drivable(grid, shard["road_quads"], invert_pose(shard["ego_pose"][present]))
    return labels


def window_labels(shard: dict[str, np.ndarray], present: int, grid: BEVGrid, cfg: LabelConfig,
                  tracks: np.ndarray) -> dict[str, np.ndarray]:  # fmt: skip
    """The labels of `tracks` (sorted track ids) in the window around `present`, all but the drivable area.

    `shard` needs ego_pose, boxes, box_track_id, box_class and frame_offsets (a nuScenes reader builds them too).
    """
    T_in, T_out = cfg.past_frames, cfg.future_frames
    frames = range(present - T_in + 1, present + T_out + 1)  # t = -(T_in - 1) .. T_out
    P0 = shard["ego_pose"][present]
    world_to_ego = invert_pose(P0)
    ids = np.arange(1, len(tracks) + 1, dtype=np.int64)

    # Boxes of every frame of the window, and of t = -1 even when T_in = 1 (the flow at t = 0 needs it).
    boxes = {t: aligned_boxes(shard, present + t, tracks, world_to_ego) for t in range(min(-T_in + 1, -1), T_out + 1)}
    maps = {t: rasterise_instances(grid, boxes[t], ids) for t in boxes}

    flow = np.zeros((T_out + 1, 2, grid.H, grid.W), dtype=np.float32)
    flow_mask = np.zeros((T_out + 1, grid.H, grid.W), dtype=bool)
    for t in range(T_out + 1):
        flow[t], flow_mask[t] = backward_flow(grid, maps[t], boxes[t], boxes[t - 1], ids)

    sl = frame_slice(shard, present)
    classes_by_track = dict(zip(shard["box_track_id"][sl].tolist(), shard["box_class"][sl].tolist()))
    return {
        "ego_motion": np.stack([world_to_ego @ shard["ego_pose"][f] for f in frames]).astype(np.float32),
        "instance": np.stack([maps[t] for t in range(T_out + 1)]),
        "flow": flow,
        "flow_mask": flow_mask,
        "boxes": boxes[0].astype(np.float32),
        "labels": np.array([classes_by_track[int(k)] for k in tracks], dtype=np.int64),
        "instance_ids": ids,
        "track_ids": tracks.astype(np.int64),
        "future_boxes": np.stack([boxes[t] for t in range(T_out + 1)]).astype(np.float32),
        "past_instance": np.stack([maps[t] for t in range(-T_in + 1, 1)]),
    }
