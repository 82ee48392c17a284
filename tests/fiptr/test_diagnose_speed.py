"""fiptr diagnose by speed: the speed bins, and the matched share and the followed ids on a hand-built sample."""

import numpy as np
import pytest

from fiptr.diagnose import Diagnosis
from fiptr.diagnose_speed import present_speeds, speed_bin
from simdata.geometry import BEVGrid


def test_bins_hold_their_lower_edge_and_speeds_come_from_the_present_boxes():
    assert [speed_bin(v) for v in (0.0, 1.99, 2.0, 9.9, 10.0, 19.9, 20.0, 35.0)] == [
        "<2", "<2", "2-10", "2-10", "10-20", "10-20", ">=20", ">=20"]  # fmt: skip
    boxes = np.zeros((3, 9))
    boxes[:, 7:] = [[0.0, 0.0], [3.0, 4.0], [-12.0, 5.0]]
    assert present_speeds(boxes, np.array([1, 2, 3])) == {1: 0.0, 2: 5.0, 3: 13.0}


def test_matched_share_and_followed_ids_on_a_hand_built_sample():
    grid = BEVGrid(-50.0, 50.0, -50.0, 50.0, 5.0)  # 20 x 20 cells; near (30 m) = rows / columns 7..12
    gt, pred = np.zeros((2, 20, 20), np.int64), np.zeros((2, 20, 20), np.int64)
    # car 1, still: stays, and its id follows it
    gt[:, 8, 8] = pred[:, 8, 8] = 1
    # car 2, 5 m/s: stays, its id is gone at t = 1
    gt[:, 8, 11] = pred[0, 8, 11] = 2
    # car 3, 13 m/s: moves a cell, its id stays behind (displaced, not gone)
    gt[0, 11, 8] = gt[1, 11, 9] = pred[0, 11, 8] = pred[1, 11, 8] = 3
    # car 4, 13 m/s: leaves the near range for the far one, its id with it
    gt[0, 10, 10] = gt[1, 2, 2] = pred[0, 10, 10] = pred[1, 2, 2] = 4
    # car 5, 25 m/s: moves a cell, its id jumps out of the near range (there, but not on the car)
    gt[0, 9, 9] = gt[1, 9, 10] = pred[0, 9, 9] = pred[1, 0, 19] = 5
    boxes = np.zeros((5, 9))
    boxes[:, 7] = [0.0, 5.0, 13.0, 13.0, 25.0]  # vx; vy = 0
    d = Diagnosis(grid, frames=2)
    d.update(pred, gt, (pred > 0).astype(float), gt_boxes=boxes, gt_ids=np.arange(1, 6))
    out = d.compute()

    near = out["matched_by_present_speed"]["near"]
    assert {b: (c["matched"], c["instances"]) for b, c in near["0"].items()} == {
        "<2": (1, 1), "2-10": (1, 1), "10-20": (2, 2), ">=20": (1, 1)}  # fmt: skip
    # t = 1: car 4 has left the near range; only car 1 is matched
    assert {b: (c["matched"], c["instances"]) for b, c in near["1"].items()} == {
        "<2": (1, 1), "2-10": (0, 1), "10-20": (0, 1), ">=20": (0, 1)}  # fmt: skip

    followed = out["followed_to_last_frame"]
    assert followed["near"] == {
        "<2": {"instances": 1, "gone": 0, "iou_over_half": 1, "median_iou_where_there": 1.0},
        "2-10": {"instances": 1, "gone": 1, "iou_over_half": 0, "median_iou_where_there": None},
        "10-20": {"instances": 1, "gone": 0, "iou_over_half": 0, "median_iou_where_there": 0.0},  # car 4 left
        ">=20": {"instances": 1, "gone": 0, "iou_over_half": 0, "median_iou_where_there": 0.0},  # in the grid
    }  # fmt: skip
    assert followed["far"]["10-20"]["instances"] == 2 and followed["far"]["10-20"]["iou_over_half"] == 1
    assert followed["far"]["10-20"]["median_iou_where_there"] == pytest.approx(0.5)


def test_without_the_present_boxes_there_is_no_breakdown_by_speed():
    grid = BEVGrid(-50.0, 50.0, -50.0, 50.0, 5.0)
    gt = np.zeros((2, 20, 20), np.int64)
    gt[:, 9, 9] = 1
    d = Diagnosis(grid, frames=2)
    d.update(gt, gt, (gt > 0).astype(float))
    out = d.compute()
    assert out["outcomes"]["near"]["1"]["matched"] == 1
    assert out["matched_by_present_speed"]["near"] == {"0": {}, "1": {}} and out["followed_to_last_frame"]["near"] == {}
