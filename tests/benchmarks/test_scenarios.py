"""Scores by scenario: the mean over seeds per entry and scenario, the tables, the grouped bars and the CLI."""

import json
from typing import Any

import numpy as np
import pytest

from benchmarks.scenarios import bars_picture, main, scenario_order, scenario_scores, scenario_tables
from fiptr.charts import SERIES
from simdata.config import SCENARIOS


def record(entry, by_scenario, samples=10):
    """by_scenario: scenario -> (iou_near, iou_far, vpq_near, vpq_far), fractions."""
    keys = ("iou_near", "iou_far", "vpq_near", "vpq_far")
    return {"entry": entry, "metrics": {"per_scenario": {s: {**dict(zip(keys, v)), "samples": samples}
                                                         for s, v in by_scenario.items()}}}  # fmt: skip


RECORDS: list[Any] = [  # partial records on purpose: only what the scenario tables read
    record("fiptr", {"roundabout": (0.5, 0.4, 0.3, 0.2), "highway": (0.9, 0.8, 0.7, 0.6)}),
    record("fiptr", {"roundabout": (0.7, 0.6, 0.5, 0.4), "highway": (0.9, 0.8, 0.7, 0.6)}),
    record("constant-velocity", {"highway": (1.0, 1.0, 1.0, 0.9), "Boston": (0.1, 0.1, 0.1, 0.1)}),
    {"entry": "old", "metrics": {"iou_near": 0.5}},  # scored before the split by scenario: left out
]


def test_scores_are_each_runs_value_in_percent_and_the_tables_show_mean_and_spread():
    scores = scenario_scores(RECORDS)
    assert list(scores) == ["fiptr", "constant-velocity"]
    assert scores["fiptr"]["roundabout"]["vpq_near"] == pytest.approx([30.0, 50.0])
    assert scenario_order(scores) == ["highway", "roundabout", "Boston"]  # the simulator's order, then the others
    lines = scenario_tables(scores)
    vpq = lines.index("| VPQ near / far | highway (10) | roundabout (10) | Boston (10) |")
    assert lines[vpq + 2] == "| fiptr | 70.0 ± 0.0 / 60.0 ± 0.0 | 40.0 ± 14.1 / 30.0 ± 14.1 | – |"
    assert lines[vpq + 3] == "| constant-velocity | 100.0 / 90.0 | – | 10.0 / 10.0 |"
    iou = lines.index("| IoU near / far | highway (10) | roundabout (10) | Boston (10) |")
    assert lines[iou + 2] == "| fiptr | 90.0 ± 0.0 / 80.0 ± 0.0 | 60.0 ± 14.1 / 50.0 ± 14.1 | – |"
    assert lines[-1] == "No test sample is of exit, merge, intersection, racetrack: the split holds no episode of them."
    assert scenario_tables({}) == []
    # nuScenes locations only: the simulator's scenarios are not missing, they are not there to have
    boston = scenario_scores([record("cv", {"Boston": (0.1, 0.1, 0.1, 0.1)})])
    assert not any(line.startswith("No test sample") for line in scenario_tables(boston))
    one = scenario_scores([record("cv", {s: (0.1, 0.1, 0.1, 0.1) for s in SCENARIOS if s != "merge"})])
    assert scenario_tables(one)[-1] == "No test sample is of merge: the split holds no episode of it."


def test_the_bars_are_as_tall_as_the_scores_in_each_entrys_colour():
    scores = scenario_scores([record("a", {"highway": (1.0, 0.5, 0.0, 0.0)}),
                              record("b", {"highway": (0.5, 1.0, 0.0, 0.0)})])  # fmt: skip
    w, h = 420, 250
    img = bars_picture(scores, size=(w, h))
    assert img.shape[1] == 2 * w and img.shape[0] > 2 * h
    top, bottom = 22, h - 24  # the plot area of a panel: 0 % at the bottom, 100 % at the top

    def height(panel, colour):
        """The tallest run of the colour's pixels in a panel, as a share of the plot area's height."""
        cols = (panel == colour).all(-1).sum(0)
        return cols.max() / (bottom - top)

    iou_near, iou_far = img[:h, :w], img[:h, w:]
    a, b = np.array(SERIES[0]), np.array(SERIES[1])
    assert height(iou_near, a) == pytest.approx(1.0, abs=0.02) and height(iou_near, b) == pytest.approx(0.5, abs=0.02)
    assert height(iou_far, a) == pytest.approx(0.5, abs=0.02) and height(iou_far, b) == pytest.approx(1.0, abs=0.02)
    assert height(img[h : 2 * h, :w], a) < 0.02  # VPQ 0: no bar
    assert (img[2 * h :] == a).all(-1).any() and (img[2 * h :] == b).all(-1).any()  # the legend


def test_the_command_writes_the_tables_and_the_bars_of_eval_files(tmp_path, capsys, matplotlib):

    for name, r in (("f", RECORDS[0]), ("cv", RECORDS[2])):
        (tmp_path / f"{name}.json").write_text(json.dumps(r["metrics"]))
    out = tmp_path / "out"
    assert main([f"fiptr={tmp_path / 'f.json'}", f"cv={tmp_path / 'cv.json'}", "--out", str(out)]) == 0
    text = (out / "SCENARIOS.md").read_text()
    assert "| fiptr | 70.0 / 60.0 | 30.0 / 20.0 | – |" in text and "![scores by scenario](scenarios.png)" in text
    assert (out / "scenarios.png").exists() and (out / "scenarios.svg").exists() == matplotlib
    import cv2

    assert cv2.imread(str(out / "scenarios.png")) is not None


def test_an_eval_file_without_scores_by_scenario_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "old.json").write_text(json.dumps({"iou_near": 0.5}))
    with pytest.raises(SystemExit):
        main([f"old={tmp_path / 'old.json'}", "--out", str(tmp_path)])
    assert "old.json: no per_scenario scores" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["no-equals-sign", "--out", str(tmp_path)])
    assert "expected NAME=EVAL.json" in capsys.readouterr().err


def test_a_suite_report_has_the_scenario_section_when_its_records_have_scores_by_scenario(tmp_path):
    from benchmarks.records import RunRecord
    from benchmarks.reports import write_reports
    from benchmarks.suites import SUITES

    suite = SUITES["main"]
    base = {"iou_near": 0.5, "iou_far": 0.4, "vpq_near": 0.3, "vpq_far": 0.2}
    rec: list[RunRecord] = [{**r, "track": "oracle-bev", "metrics": {**base, **r["metrics"]}} for r in RECORDS[:3]]
    write_reports(tmp_path, suite, rec)
    text = (tmp_path / "RESULTS.md").read_text()
    assert "## By scenario" in text and "| fiptr | 70.0 ± 0.0 / 60.0 ± 0.0 | 40.0 ± 14.1 / 30.0 ± 14.1 | – |" in text
    assert "![IoU and VPQ by scenario](scenarios.png)" in text and (tmp_path / "scenarios.png").exists()
    assert text.index("| entry |") < text.index("## By scenario")  # the main table stays first (results_doc)
    (tmp_path / "old").mkdir()
    write_reports(tmp_path / "old", suite, [{**RECORDS[3], "track": "oracle-bev",
                                             "metrics": base}])  # fmt: skip
    assert "By scenario" not in (tmp_path / "old" / "RESULTS.md").read_text()
