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


def test_a_true_box_is_matched_once_a_second_prediction_on_it_is_a_false_positive():
    # two predictions on box A, none on B: a true positive at recall 1/2, then a false positive at the same recall;
    # interpolated precision 1 below recall 0.5, 1/2 at it (the later point, as the devkit's np.interp) and 0
    # beyond, so AP = (39 + (0.5 - 0.1) / 0.9) / 90 at every threshold (both would match without the rule: AP 1)
    r = one_sample([box(0.1, 0), box(0, 0.1)], [0.9, 0.8], [0, 0], [box(0, 0), box(-20, 0)], [0, 0], num_classes=1)
    assert r["map"] == pytest.approx((39 + 0.4 / 0.9) / 90)


def test_the_velocity_error_is_a_running_mean_in_score_order_read_at_the_recall_points():
    # three true positives of errors 1, 2, 3 m/s: running means 1, 1.5, 2 at recall 1/3, 2/3, 1, a line
    # f(r) = 0.5 + 1.5 r from r = 1/3 (1 below it); AVE = mean of f(k / 100), k = 11..100
    # = (23 + 67 * 0.5 + 0.015 * (34 + ... + 100)) / 90 = 123.835 / 90
    gt = [box(0, 0), box(10, 0), box(20, 0)]
    pred = [box(0, 0, 1, 0), box(10, 0, 0, 2), box(20, 0, -3, 0)]
    r = one_sample(pred, [0.9, 0.6, 0.3], [0, 0, 0], gt, [0, 0, 0], num_classes=1)
    assert r["map"] == pytest.approx(1.0) and r["mave"] == pytest.approx(123.835 / 90)
    # across samples too: the same boxes split into two samples give the same curve
    m = DetectionMetrics(1)
    for pick in ([0, 1], [2]):
        m.update({"boxes": np.array([pred[i] for i in pick], float), "scores": np.array([0.9, 0.6, 0.3])[pick],
                  "labels": np.zeros(len(pick), int)},
                 {"boxes": np.array([gt[i] for i in pick], float), "labels": np.zeros(len(pick), int)})  # fmt: skip
    assert m.compute()["mave"] == pytest.approx(123.835 / 90)
