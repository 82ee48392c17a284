"""`fiptr diagnose` by speed: which cars a model loses, by each ground-truth instance's ground speed at t = 0.

Two tallies per range (near, far): the share of the instances matched (IoU > 0.5) in each frame, per speed bin;
and the instances matched at t = 0 and still in the range in the last frame, followed there under the same
predicted id (VPQ's id memory asks exactly this): whether that id still covers them with IoU > 0.5, how well it
does where it is still there, and how often it is gone from the whole grid. A model that cannot carry fast cars
far shows in the 10-20 m/s bin; one that fails everywhere, in all of them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from simdata.geometry import VX, VY

SPEED_EDGES_M_S = (2.0, 10.0, 20.0)  # still, slow traffic, fast; 20 m/s is 40 m over the 2 s horizon
SPEED_BINS = ("<2", "2-10", "10-20", ">=20")


def speed_bin(speed_m_s: float) -> str:
    """The SPEED_BINS label of a ground speed in m/s (a bin holds its lower edge)."""
    return SPEED_BINS[int(np.searchsorted(SPEED_EDGES_M_S, speed_m_s, "right"))]


def present_speeds(boxes: np.ndarray, ids: np.ndarray) -> dict[int, float]:
    """{instance id: ground speed m/s} of the present boxes [N, 9] and their ids [N]."""
    return {int(g): float(np.hypot(b[VX], b[VY])) for g, b in zip(ids.tolist(), boxes)}


class SpeedBreakdown:
    """Accumulates both tallies over samples and frames; `compute()` gives them as JSON-ready dicts.

    Instances without a box at t = 0 (only with FIERY's newborn labels) have no speed and are left out.
    """

    def __init__(self, ranges: list[str], frames: int) -> None:
        self.matched = {r: [{b: [0, 0] for b in SPEED_BINS} for _ in range(frames)] for r in ranges}  # [hit, all]
        self.iou: dict[str, dict[str, list[float]]] = {r: {b: [] for b in SPEED_BINS} for r in ranges}  # ids there
        self.gone = {r: {b: 0 for b in SPEED_BINS} for r in ranges}

    def update_frame(self, name: str, t: int, outcome: dict[int, str], speeds: dict[int, float]) -> None:
        """One frame of one range: `outcome` {gt id: OUTCOMES entry} of `frame_breakdown`."""
        for g, o in outcome.items():
            if g in speeds:
                cell = self.matched[name][t][speed_bin(speeds[g])]
                cell[0] += o == "matched"
                cell[1] += 1

    def follow(self, name: str, match: dict[int, int], pred: np.ndarray, gt: np.ndarray, in_range: np.ndarray,
               speeds: dict[int, float]) -> None:  # fmt: skip
        """The instances matched at t = 0 in range `name` (match {gt id: pred id}), in the last frame: pred, gt
        [H, W] ids of the whole grid there, in_range [H, W] bool the range's cells. An instance that has left the
        range is not counted; an id with no cell anywhere is gone; the IoU is taken over the whole grid."""
        for g, p in match.items():
            truth = gt == g
            if g not in speeds or not (truth & in_range).any():
                continue
            key, mine = speed_bin(speeds[g]), pred == p
            if mine.any():
                self.iou[name][key].append(float((mine & truth).sum() / (mine | truth).sum()))
            else:
                self.gone[name][key] += 1

    def compute(self) -> dict[str, Any]:
        matched = {
            name: {str(t): {b: {"matched": m, "instances": n} for b, (m, n) in by.items() if n}
                   for t, by in enumerate(frames)}
            for name, frames in self.matched.items()
        }  # fmt: skip
        followed: dict[str, dict[str, dict[str, Any]]] = {}
        for name, by in self.iou.items():
            followed[name] = {}
            for b, ious in by.items():
                count = len(ious) + self.gone[name][b]
                if count:
                    median = float(np.median(ious)) if ious else None
                    followed[name][b] = {"instances": count, "gone": self.gone[name][b],
                                         "iou_over_half": sum(x > 0.5 for x in ious),
                                         "median_iou_where_there": median}  # fmt: skip
        return {"matched_by_present_speed": matched, "followed_to_last_frame": followed}
