"""Which vehicles the instance maps count, where the peers disagree: `fiptr eval --newborns --drop-invisible`.

This project (and PowerBEV) counts the vehicles a sample's present frame holds; FIERY also counts vehicles
that first enter the range in a future frame (newborns). FIERY and PowerBEV drop vehicles of nuScenes
visibility level 1 (0-40 % visible). A LabelConvention redraws a sample's `instance` maps by its rule, so a
score here can be set beside a number in a peer's paper; the boxes, flow and the other keys stay the
sample's own (box mAP is scored on the present frame's instances either way).

The rule: a vehicle qualifies at frame t (0..T_out) when its centre lies inside the BEV range, the dataset's
own rule sees it at t (visible pixels, or a nuScenes reader's TargetRule) and its visibility level is at least
`min_visibility`. Counted are the vehicles that qualify at t = 0, and with `newborns` those that first qualify
later; each is drawn from its first qualifying frame on, wherever it is. Where this differs from the peers:
FIERY drops every level-1 annotation frame by frame (a vehicle can vanish and come back), here a counted
vehicle stays, as in PowerBEV; PowerBEV also counts a vehicle seen at level >= 2 only in a past frame
(t = -2, -1), and draws only boxes whose footprint lies wholly inside the range, here the centre decides.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from simdata.config import LabelConfig
from simdata.geometry import BEVGrid, invert_pose, transform_boxes
from simdata.labels import rasterise_instances
from simdata.sample import aligned_boxes, frame_slice, inside_range


@dataclass(frozen=True)
class LabelConvention:
    """newborns: also count vehicles that first qualify in a future frame (FIERY). min_visibility: 2 drops
    vehicles of nuScenes visibility level 1 (FIERY, PowerBEV); 1 keeps them (this project)."""

    newborns: bool = False
    min_visibility: int = 1

    def __post_init__(self) -> None:
        if self.min_visibility not in (1, 2, 3, 4):
            raise ValueError(f"min_visibility must be a nuScenes visibility level 1..4, got {self.min_visibility}")

    @property
    def is_default(self) -> bool:
        return not self.newborns and self.min_visibility == 1


def counted_instances(shard: dict[str, np.ndarray], present: int, grid: BEVGrid, cfg: LabelConfig,
                      targets: np.ndarray, convention: LabelConvention, seen: Callable[[int], np.ndarray],
                      level: Callable[[int], np.ndarray]) -> np.ndarray:  # fmt: skip
    """Instance maps [T_out + 1, H, W] of the vehicles `convention` counts (module docstring). `targets` are the
    sample's instances (sorted track ids, ids 1..N): a counted target keeps its id, the other vehicles counted
    follow in track order. seen(f) and level(f) give, for the boxes of frame f, the dataset's rule and their
    visibility levels."""
    world_to_ego = invert_pose(shard["ego_pose"][present])
    first: dict[int, int] = {}  # track -> the first frame t it qualifies
    for t in range(cfg.future_frames + 1):
        f = present + t
        sl = frame_slice(shard, f)
        ok = inside_range(grid, transform_boxes(world_to_ego, shard["boxes"][sl])) & seen(f)
        if convention.min_visibility > 1:  # levels cost a projection of every box
            ok &= level(f) >= convention.min_visibility
        for k in shard["box_track_id"][sl][ok]:
            first.setdefault(int(k), t)
    counted = sorted(k for k, t in first.items() if t == 0 or convention.newborns)
    ids = {int(k): i + 1 for i, k in enumerate(targets)}  # a target keeps its id, the others follow
    for k in counted:
        ids.setdefault(k, len(ids) + 1)
    tracks = np.array(counted, dtype=np.int64)
    starts = np.array([first[k] for k in counted])
    maps = []
    for t in range(cfg.future_frames + 1):
        boxes = aligned_boxes(shard, present + t, tracks, world_to_ego)
        boxes[starts > t] = np.nan
        maps.append(rasterise_instances(grid, boxes, np.array([ids[k] for k in counted], dtype=np.int64)))
    return np.stack(maps)
