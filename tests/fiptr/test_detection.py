"""nuScenes-style mAP and mAVE of the box branch against hand-worked cases."""

import numpy as np
import pytest

from fiptr.detection import DetectionMetrics, average_precision


def box(x, y, vx=0.0, vy=0.0):
    return [x, y, 0.0, 4.5, 1.8, 1.5, 0.0, vx, vy]


def one_sample(pred_boxes, scores, labels, gt_boxes, gt_labels, num_classes=2):
    m = DetectionMetrics(num_classes)
    m.update({"boxes": np.array(pred_boxes, dtype=float).reshape(-1, 9), "scores": np.array(scores),
              "labels": np.array(labels)},
             {"boxes": np.array(gt_boxes, dtype=float).reshape(-1, 9), "labels": np.array(gt_labels)})  # fmt: skip
    return m.compute()


def test_perfect_detections_score_one_and_no_velocity_error():
    r = one_sample([box(0, 0, 3, 1), box(10, 5)], [0.9, 0.8], [0, 1], [box(0, 0, 3, 1), box(10, 5)], [0, 1])
    assert r["map"] == pytest.approx(1.0) and r["mave"] == pytest.approx(0.0)


def test_a_box_0_7_m_off_misses_only_the_half_metre_threshold_and_its_velocity_error_is_read():
    r = one_sample([box(0.7, 0, 2, 0)], [0.9], [0], [box(0, 0, 0, 0)], [0])
    assert r["ap"][0] == {"0.5": 0.0, "1.0": pytest.approx(1.0), "2.0": pytest.approx(1.0), "4.0": pytest.approx(1.0)}
    assert r["map"] == pytest.approx(0.75)  # class 1 has no ground truth: left out
    assert r["mave"] == pytest.approx(2.0)


def test_a_confident_false_positive_before_the_true_positive():
    # precision 0, 1/2 at recall 0, 1/2 -> interpolated p = r up to r = 0.5, 0 beyond:
    # AP = sum_{k=1..40} 0.01 k / 90 / 0.9 = 8.2 / 81
    tp = np.array([False, True])
    assert average_precision(tp, n_gt=2) == pytest.approx(8.2 / 81)
    r = one_sample([box(30, 30), box(0, 0)], [0.9, 0.8], [0, 0], [box(0, 0), box(-20, 0)], [0, 0], num_classes=1)
    assert r["map"] == pytest.approx(8.2 / 81)


def test_no_true_positive_gives_zero_ap_and_the_capped_velocity_error():
    r = one_sample([box(30, 30)], [0.9], [0], [box(0, 0)], [0], num_classes=1)
    assert r["map"] == 0.0 and r["mave"] == 1.0
