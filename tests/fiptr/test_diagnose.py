"""fiptr diagnose: the outcome of every ground-truth instance on hand-built frames, the id switches and false
positives it counts, and the command end to end on a tiny checkpoint."""

import json

import numpy as np
import pytest

from fiptr.cli import main
from fiptr.diagnose import Diagnosis, frame_breakdown
from simdata.geometry import BEVGrid


def paint(shape, cells_by_id):
    a = np.zeros(shape, np.int64)
    for i, cells in cells_by_id.items():
        for r, c in cells:
            a[r, c] = i
    return a


def row(r, cols):
    return [(r, c) for c in cols]


def test_every_outcome_on_a_hand_built_frame():
    gt = paint((6, 8), {
        1: row(0, [0, 1]),  # matched exactly by pred 10
        2: row(2, [0, 1]), 3: row(2, [3, 4]),  # both inside pred 20's one mask: merged
        4: row(4, [0, 1, 2, 3]),  # split in halves by preds 30 and 31 (IoU 0.5 each, not > 0.5): fragmented
        5: row(0, [6, 7]),  # inside pred 40, which is 2.5x too large (IoU 0.4): poor overlap
        6: row(5, [0, 1]),  # no prediction, probability 0.2 > 0.1 there: under the threshold
        7: row(5, [4, 5]),  # nothing at all: missed
    })  # fmt: skip
    pred = paint((6, 8), {
        10: row(0, [0, 1]), 20: row(2, range(5)), 30: row(4, [0, 1]), 31: row(4, [2, 3]),
        40: row(0, [6, 7]) + row(1, [5, 6, 7]), 50: row(5, [7]),
    })  # fmt: skip
    prob = np.where(pred > 0, 0.9, 0.0)
    prob[5, 0:2] = 0.2
    b = frame_breakdown(pred, gt, prob)
    assert b["outcome"] == {1: "matched", 2: "merged", 3: "merged", 4: "fragmented", 5: "poor_overlap",
                            6: "under_threshold", 7: "missed"}  # fmt: skip
    assert b["match"] == {1: 10}
    assert b["fp"] == {20: 5, 30: 2, 31: 2, 40: 5, 50: 1}
    assert b["score"] == pytest.approx(dict.fromkeys([10, 20, 30, 31, 40, 50], 0.9))


def test_empty_frames_give_no_outcomes():
    b = frame_breakdown(np.zeros((4, 4), np.int64), np.zeros((4, 4), np.int64), np.zeros((4, 4)))
    assert b == {"outcome": {}, "match": {}, "fp": {}, "score": {}}


def test_diagnosis_counts_id_switches_false_positive_areas_and_query_centres():
    grid = BEVGrid(-50.0, 50.0, -50.0, 50.0, 5.0)  # 20 x 20 cells of 25 m^2; near = rows/cols 7..12
    gt = np.zeros((2, 20, 20), np.int64)
    gt[:, 9, 9] = 1  # one car, still, in the near range
    pred = np.zeros_like(gt)
    pred[0, 9, 9] = 3  # query 2 at t = 0 ...
    pred[1, 9, 9] = 5  # ... query 4 at t = 1: VPQ's id switch
    pred[1, 0, 0] = 2  # a 25 m^2 false positive in the far range only
    query_scores = np.array([0.1, 0.2, 0.8, 0.3, 0.6])
    boxes = np.zeros((5, 9))
    boxes[2, :2] = (-2.5 + 3.0, -2.5 + 4.0)  # query 2's centre, 5 m from the car's (cell (9, 9) is at (-2.5, -2.5))
    d = Diagnosis(grid, frames=2)
    d.update(pred, gt, (pred > 0).astype(float), query_scores=query_scores, boxes=boxes,
             gt_boxes=np.array([[-2.5, -2.5, 0, 4, 2, 1.5, 0, 0, 0]]), gt_ids=np.array([1]))  # fmt: skip
    out = d.compute()
    for r in ("near", "far"):
        assert out["outcomes"][r]["0"]["matched"] == out["outcomes"][r]["1"]["matched"] == 1
        assert out["outcomes"][r]["0"]["switched"] == 0 and out["outcomes"][r]["1"]["switched"] == 1
    assert out["false_positives_by_area_m2"]["far"]["1"]["16-64"] == 1
    assert sum(out["false_positives_by_area_m2"]["near"]["1"].values()) == 0
    assert sum(out["query_scores"]["all"]) == 5 and out["query_scores"]["matched"][8] == 1  # 0.8 in [0.8, 0.9)
    assert out["centre_error_m"]["median"] == pytest.approx(5.0)


def test_cli_diagnose_writes_json_and_picture(tmp_path, capsys):
    from simdata.config import DATA_PRESETS
    from simdata.generate import generate_dataset

    data = tmp_path / "ds"
    generate_dataset(DATA_PRESETS["tiny"], data, workers=1, progress=False)
    run = tmp_path / "run"
    sets = ["--set", "train.val_every=2", "--set", "train.val_samples=2"]
    assert main(["train", "--data", str(data), "--out", str(run), "--preset", "tiny", "--input", "oracle-bev",
                 "--steps", "2", "--quiet", *sets]) == 0  # fmt: skip
    assert main(["diagnose", "--checkpoint", str(run / "checkpoint.pt"), "--data", str(data), "--limit", "3",
                 "--quiet"]) == 0  # fmt: skip
    result = json.loads((run / "diagnosis_val.json").read_text())
    assert (run / "diagnosis_val.png").stat().st_size > 1000
    assert result["samples"] == 3 and set(result["outcomes"]) == {"near", "far"}
    far0 = result["outcomes"]["far"]["0"]
    assert far0["instances"] == sum(far0[o] for o in ("matched", "merged", "fragmented", "poor_overlap",
                                                      "under_threshold", "missed")) > 0  # fmt: skip
    assert "0.3" in result["threshold_sweep"] and "detection" in result
    assert "preferred mask threshold" in capsys.readouterr().out
    # the dense baseline's instances come from post-processing: no mask threshold to sweep or prefer
    dense = tmp_path / "dense"
    assert main(["train", "--data", str(data), "--out", str(dense), "--preset", "tiny", "--input", "oracle-bev",
                 "--steps", "2", "--quiet", "--set", "model.kind=dense", "--set", "model.predictor.kind=cnn",
                 *sets]) == 0  # fmt: skip
    assert main(["diagnose", "--checkpoint", str(dense / "checkpoint.pt"), "--data", str(data), "--limit", "2",
                 "--quiet"]) == 0  # fmt: skip
    result = json.loads((dense / "diagnosis_val.json").read_text())
    assert "threshold_sweep" not in result and "preferred_threshold" not in result and "detection" not in result
    assert result["outcomes"]["near"]["0"]["instances"] > 0 and (dense / "diagnosis_val.png").stat().st_size > 1000
    assert "preferred mask threshold" not in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        main(["diagnose", "--checkpoint", str(tmp_path / "nothing.pt"), "--data", str(data)])
    assert e.value.code == 2 and "--checkpoint" in capsys.readouterr().err
    # a reference predictor: the same diagnosis, its footprints its "probability"; static is exact at t = 0
    out = tmp_path / "static" / "diagnosis.json"
    assert main(["diagnose", "--predictor", "static", "--data", str(data), "--split", "val", "--limit", "3",
                 "--out", str(out), "--quiet"]) == 0  # fmt: skip
    result = json.loads(out.read_text())
    assert result["predictor"] == "static" and out.with_suffix(".png").stat().st_size > 1000
    for r in ("near", "far"):
        zero = result["outcomes"][r]["0"]
        assert zero["matched"] == zero["instances"] > 0
        assert sum(c["matched"] for c in result["matched_by_present_speed"][r]["0"].values()) == zero["matched"]
    printed = capsys.readouterr().out
    assert "matched by speed at t = 0" in printed and "the ids matched at t = 0" in printed
    matched0 = sum(c["matched"] for c in result["matched_by_present_speed"]["far"]["0"].values())
    followed = result["followed_to_last_frame"]["far"].values()
    assert 0 < sum(c["instances"] for c in followed) <= matched0 and all(c["gone"] == 0 for c in followed)
    with pytest.raises(SystemExit) as e:
        main(["diagnose", "--predictor", "static", "--data", str(data)])
    assert e.value.code == 2 and "--out" in capsys.readouterr().err
