"""Hand-worked checks of `fiptr.metrics.InstanceMetrics` against FIERY's IoU and VPQ rules."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from fiptr.metrics import InstanceMetrics


def seq(*frames: list[list[int]]) -> np.ndarray:
    """One sample from 2-D frames: returns (1, T, H, W) int64."""
    return np.asarray(frames, dtype=np.int64)[None]


def score(pred: np.ndarray | torch.Tensor, gt: np.ndarray | torch.Tensor) -> dict[str, float]:
    m = InstanceMetrics()
    m.update(pred, gt)
    return m.compute()


def random_pair(rng: np.random.Generator, B: int = 3, T: int = 4, H: int = 16, W: int = 16):
    """Block-shaped gt instances and a noisy, partly relabelled prediction of them, (B, T, H, W) each."""
    gt = np.zeros((B, T, H, W), np.int64)
    for b in range(B):
        for k in range(1, 6):
            r, c = rng.integers(0, H - 4), rng.integers(0, W - 4)
            for t in range(T):
                if rng.random() < 0.8:  # instances vanish and reappear
                    dr, dc = rng.integers(-1, 2, size=2)
                    gt[b, t, max(r + dr, 0) : r + dr + 4, max(c + dc, 0) : c + dc + 4] = k
    pred = gt.copy()
    flip = rng.random(pred.shape) < 0.15
    pred[flip] = rng.integers(0, 7, size=int(flip.sum()))
    for b, t in zip(*np.nonzero(rng.random((B, T)) < 0.3)):  # frames that relabel instance 1 as 6: switches
        pred[b, t][pred[b, t] == 1] = 6
    return pred, gt


def reference(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """A direct, loop-over-ids transcription of FIERY's IoU and PanopticMetric (vehicle class)."""
    seg_tp = seg_fp = seg_fn = tp = fp = fn = 0
    iou_sum = 0.0
    for b in range(gt.shape[0]):
        mapping: dict[int, int] = {}
        for t in range(gt.shape[1]):
            g, p = gt[b, t], pred[b, t]
            seg_tp += int(((g > 0) & (p > 0)).sum())
            seg_fp += int(((g == 0) & (p > 0)).sum())
            seg_fn += int(((g > 0) & (p == 0)).sum())
            matched_g, matched_p = set(), set()
            for gid in np.unique(g[g > 0]):
                for pid in np.unique(p[p > 0]):
                    inter = int(((g == gid) & (p == pid)).sum())
                    union = int(((g == gid) | (p == pid)).sum())
                    if 2 * inter > union:
                        matched_g.add(gid)
                        matched_p.add(pid)
                        if gid in mapping and mapping[gid] != pid:
                            fn += 1
                            fp += 1
                        else:
                            tp += 1
                            iou_sum += inter / union
                        mapping[gid] = pid
            fn += len(set(np.unique(g[g > 0])) - matched_g)
            fp += len(set(np.unique(p[p > 0])) - matched_p)
    denom = seg_tp + seg_fp + seg_fn
    return {"iou": seg_tp / denom if denom else 0.0, "vpq": iou_sum / max(tp + fp / 2 + fn / 2, 1)}


def test_perfect_prediction_with_other_ids_scores_one():
    gt = seq(
        [[1, 1, 0, 0], [1, 1, 0, 2], [0, 0, 0, 2], [0, 0, 0, 0]],
        [[0, 1, 1, 0], [0, 1, 1, 0], [0, 0, 0, 2], [0, 0, 0, 2]],
    )
    pred = np.where(gt == 1, 7, np.where(gt == 2, 3, 0))  # ids need only be consistent over T
    assert score(pred, gt) == {"iou": 1.0, "vpq": 1.0}


def test_frames_without_background_pixels():
    # One instance covering everything (no id 0 anywhere) must not be mistaken for background.
    full = np.full((1, 2, 3, 3), 4, np.int64)
    assert score(full, full) == {"iou": 1.0, "vpq": 1.0}


def test_all_background_and_nothing_updated_give_zero():
    assert InstanceMetrics().compute() == {"iou": 0.0, "vpq": 0.0}
    assert InstanceMetrics().compute_per_frame() == []
    zeros = np.zeros((2, 3, 5, 5), np.int64)
    assert score(zeros, zeros) == {"iou": 0.0, "vpq": 0.0}


def test_single_miss():
    # gt: A = 4 px (id 1), B = 3 px (id 2); pred finds A exactly and misses B.
    gt = seq([[1, 1, 0, 0], [1, 1, 0, 2], [0, 0, 0, 2], [0, 0, 0, 2]])
    pred = np.where(gt == 1, 1, 0)
    r = score(pred, gt)
    assert r["iou"] == pytest.approx(4 / 7)  # TP 4 px, FN 3 px
    assert r["vpq"] == pytest.approx(1 / (1 + 0.5))  # A: TP with IoU 1; B: FN


def test_false_positive_on_background():
    # gt A = 4 px; pred covers 3 of them (IoU 3/4) and adds a 1-px blob (id 2) on background.
    gt = seq([[1, 1, 0, 0], [1, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]])
    pred = seq([[1, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 2], [0, 0, 0, 0]])
    r = score(pred, gt)
    assert r["iou"] == pytest.approx(3 / 5)  # TP 3, FN 1, FP 1 px
    assert r["vpq"] == pytest.approx(0.75 / (1 + 0.5))  # one TP of IoU 0.75, the blob is an FP (no void)


BOX = [[1, 1, 0], [1, 1, 0], [0, 0, 0]]
EMPTY = [[0, 0, 0], [0, 0, 0], [0, 0, 0]]


def relabel(frame: list[list[int]], new_id: int) -> list[list[int]]:
    return [[new_id if v else 0 for v in row] for row in frame]


def test_id_switch_costs_fn_and_fp_and_no_iou():
    gt = seq(BOX, BOX)
    pred = seq(relabel(BOX, 1), relabel(BOX, 2))
    r = score(pred, gt)
    assert r["iou"] == 1.0  # the binary segmentation is perfect
    assert r["vpq"] == pytest.approx(1 / (1 + 0.5 + 0.5))  # t0: TP, IoU 1; t1: switch, FN 1 + FP 1


def test_memory_follows_the_latest_match():
    # pred ids 1, 2, 2: only t1 switches, because the switch itself updates the memory to 2.
    m = InstanceMetrics()
    m.update(seq(relabel(BOX, 1), relabel(BOX, 2), relabel(BOX, 2)), seq(BOX, BOX, BOX))
    assert m.compute()["vpq"] == pytest.approx(2 / (2 + 0.5 + 0.5))
    # pred ids 1, 2, 1: switching back is a second switch.
    m.reset()
    m.update(seq(relabel(BOX, 1), relabel(BOX, 2), relabel(BOX, 1)), seq(BOX, BOX, BOX))
    assert m.compute()["vpq"] == pytest.approx(1 / (1 + 1 + 1))


def test_pred_id_moving_to_another_gt_is_not_a_switch():
    # The memory is keyed on the gt id: pred 1 tracks gt 1 at t0, then gt 2 (first seen) at t1.
    gt = seq([[1, 1, 0], [0, 0, 0], [0, 0, 0]], [[0, 0, 0], [0, 0, 0], [0, 2, 2]])
    pred = seq([[1, 1, 0], [0, 0, 0], [0, 0, 0]], [[0, 0, 0], [0, 0, 0], [0, 1, 1]])
    assert score(pred, gt)["vpq"] == 1.0  # two TPs of IoU 1


def test_reappearing_gt_with_new_pred_id_is_a_switch():
    # gt absent at t1: the memory survives, so pred id 2 at t2 is a switch.
    r = score(seq(relabel(BOX, 1), EMPTY, relabel(BOX, 2)), seq(BOX, EMPTY, BOX))
    assert r["vpq"] == pytest.approx(1 / (1 + 0.5 + 0.5))  # t0 TP; t2 FN + FP
    # gt present but missed at t1: one more FN, the switch at t2 still counts.
    r = score(seq(relabel(BOX, 1), EMPTY, relabel(BOX, 2)), seq(BOX, BOX, BOX))
    assert r["vpq"] == pytest.approx(1 / (1 + 0.5 + 1))  # t0 TP; t1 FN; t2 FN + FP


def test_iou_of_exactly_half_does_not_match():
    gt = np.zeros((1, 1, 20, 20), np.int64)
    gt[0, 0, :10] = 1  # 200 px
    half, above = np.zeros_like(gt), np.zeros_like(gt)
    half.reshape(-1)[:100] = 1  # 100 px inside the gt: IoU 100/200 = 0.5
    above.reshape(-1)[:101] = 1  # 101 px inside: IoU 101/200 = 0.505
    assert score(half, gt)["vpq"] == 0.0  # no match: FN 1 + FP 1, no IoU
    assert score(above, gt)["vpq"] == pytest.approx(0.505)  # TP 1 with IoU 0.505
    assert score(half, gt)["iou"] == pytest.approx(0.5)  # the segmentation IoU is unaffected


def test_matches_a_direct_transcription_of_fiery():
    pred, gt = random_pair(np.random.default_rng(0))
    got, want = score(pred, gt), reference(pred, gt)
    assert 0.2 < want["vpq"] < 0.95  # the data exercises matches, misses and switches
    assert got["iou"] == pytest.approx(want["iou"], rel=1e-12)
    assert got["vpq"] == pytest.approx(want["vpq"], rel=1e-12)


def test_two_updates_equal_one_concatenated_update():
    rng = np.random.default_rng(1)
    (p1, g1), (p2, g2) = random_pair(rng, B=2), random_pair(rng, B=3)
    m = InstanceMetrics()
    m.update(p1, g1)
    m.update(p2, g2)
    whole = score(np.concatenate([p1, p2]), np.concatenate([g1, g2]))
    assert m.compute() == pytest.approx(whole, rel=1e-12)
    assert m.compute() != pytest.approx(score(p2, g2), rel=1e-6)  # the first update was kept


def test_id_memory_resets_between_samples():
    # Sample 0: gt 1 <-> pred 1 in both frames. Sample 1: gt 1 <-> pred 2, plus a pred-1 blob elsewhere.
    s1 = [[2, 2, 0], [2, 2, 0], [0, 0, 1]]
    pred = np.concatenate([seq(relabel(BOX, 1), relabel(BOX, 1)), seq(s1, s1)])
    gt = np.concatenate([seq(BOX, BOX), seq(BOX, BOX)])
    # 4 TPs of IoU 1 and the blob's 2 FPs: 4 / (4 + 1). Carrying the memory over would give 3 / (3 + 2).
    assert score(pred, gt)["vpq"] == pytest.approx(4 / 5)


def test_reset_forgets_counts_and_T():
    m = InstanceMetrics()
    m.update(seq(BOX), seq(EMPTY))
    m.reset()
    m.update(seq(BOX, BOX), seq(BOX, BOX))  # another T is fine after reset
    assert m.compute() == {"iou": 1.0, "vpq": 1.0}


def test_per_frame_breakdown():
    # The id-switch case: t0 TP with IoU 1, t1 a switch (memory carried from t0).
    m = InstanceMetrics()
    m.update(seq(relabel(BOX, 1), relabel(BOX, 2)), seq(BOX, BOX))
    assert m.compute_per_frame() == [{"iou": 1.0, "vpq": 1.0}, {"iou": 1.0, "vpq": 0.0}]

    pred, gt = random_pair(np.random.default_rng(2), T=3)
    m = InstanceMetrics()
    m.update(pred, gt)
    frames = m.compute_per_frame()
    assert len(frames) == 3
    # IoU has no memory, so frame t alone gives the same number; VPQ's memory is empty at t0.
    for t in range(3):
        assert frames[t]["iou"] == pytest.approx(score(pred[:, t : t + 1], gt[:, t : t + 1])["iou"])
    assert frames[0]["vpq"] == pytest.approx(score(pred[:, :1], gt[:, :1])["vpq"])
    lo, hi = min(f["iou"] for f in frames), max(f["iou"] for f in frames)
    assert lo <= m.compute()["iou"] <= hi  # a pooled ratio lies between the per-frame ratios


def test_torch_and_numpy_agree():
    pred, gt = random_pair(np.random.default_rng(3))
    want = score(pred, gt)
    assert score(torch.from_numpy(pred), torch.from_numpy(gt)) == want
    assert score(torch.from_numpy(pred).int(), gt.astype(np.uint8)) == want


def test_large_ids_are_compacted_like_small_ones():
    pred, gt = random_pair(np.random.default_rng(4))
    big = score(np.where(pred > 0, pred + 10**9, 0), np.where(gt > 0, gt * 10**7, 0))
    assert big == pytest.approx(score(pred, gt), rel=1e-12)


def test_bad_inputs_raise():
    m = InstanceMetrics()
    with pytest.raises(ValueError, match=r"pred \(1, 2, 3, 3\), gt \(1, 1, 3, 3\)"):
        m.update(seq(BOX, BOX), seq(BOX))
    with pytest.raises(ValueError, match="B, T, H, W"):
        m.update(np.zeros((3, 3), np.int64), np.zeros((3, 3), np.int64))
    m.update(seq(BOX, BOX), seq(BOX, BOX))
    with pytest.raises(ValueError, match=r"T=2.*\(1, 3, 3, 3\)"):
        m.update(seq(BOX, BOX, BOX), seq(BOX, BOX, BOX))
    with pytest.raises(ValueError, match="negative"):
        m.update(-seq(BOX, BOX), seq(BOX, BOX))
    with pytest.raises(TypeError, match="integer"):
        m.update(seq(BOX, BOX).astype(np.float32), seq(BOX, BOX))


def test_the_near_range_scores_only_the_central_30_m_and_the_far_range_the_whole_grid():
    from fiptr.evaluate import RangeMetrics
    from simdata.geometry import BEVGrid

    grid = BEVGrid(-50.0, 50.0, -50.0, 50.0, 1.0)  # `small`'s: the near range is cells 35:65
    gt = np.zeros((1, 1, 100, 100), np.int64)
    gt[0, 0, 48:52, 48:52] = 1  # a car beside the ego, found
    gt[0, 0, 0:4, 0:4] = 2  # one 50 m away, missed
    pred = np.zeros_like(gt)
    pred[0, 0, 48:52, 48:52] = 7
    for k, row in enumerate((34, 35, 64, 65)):  # one-cell false positives just outside and just inside the crop
        pred[0, 0, row, 50] = 10 + k
    scores = RangeMetrics(grid)
    scores.update(pred, gt)
    out = scores.compute()
    # near: the found car and the false positives at rows 35 and 64: VPQ 1 / (1 + 2 / 2), IoU 16 / 18
    assert out["vpq_near"] == pytest.approx(1 / 2) and out["iou_near"] == pytest.approx(16 / 18)
    # far: the missed car and all four false positives too: VPQ 1 / (1 + 4 / 2 + 1 / 2), IoU 16 / (16 + 16 + 4)
    assert out["vpq_far"] == pytest.approx(1 / 3.5) and out["iou_far"] == pytest.approx(16 / 36)
