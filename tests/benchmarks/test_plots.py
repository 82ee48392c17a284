"""The horizon curves average the per-frame metrics over seeds; the plot draws one line per entry."""

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks.plots import PALETTE, PANELS, horizon_curves, horizon_plot


def record(entry, values):
    frames = {str(t): {k: v for k, _ in PANELS} for t, v in enumerate(values)}
    return {"entry": entry, "metrics": {"per_frame": frames}}


def test_curves_are_the_mean_over_runs_in_percent_and_the_plot_draws_each_entry():
    records = [record("a", [1.0, 0.5]), record("a", [0.8, 0.3]), record("b", [0.2, 0.1]), {"entry": "x", "metrics": {}}]
    curves = horizon_curves(records)
    assert list(curves) == ["a", "b"]  # an entry without per-frame metrics is left out
    assert curves["a"]["vpq_far"] == pytest.approx([90.0, 40.0]) and curves["b"]["iou_near"] == pytest.approx([20, 10])
    img = horizon_plot(curves, size=200)
    assert img.shape[1] == 800 and img.dtype == np.uint8
    for colour in PALETTE[:2]:
        assert (img[:200] == colour).all(-1).sum() > 50  # each entry's line is in the panels


def test_every_entry_of_a_long_suite_gets_a_line_of_its_own_colour():
    curves = horizon_curves([record(f"e{i}", [0.1 * i, 0.05 * i]) for i in range(7)])  # the main suite's 7
    img = horizon_plot(curves, size=200)
    colours = PALETTE[:7].astype(int)
    assert min(np.abs(a - b).sum() for i, a in enumerate(colours) for b in colours[i + 1 :]) > 60
    for colour in colours:
        assert (img[200:] == colour).all(-1).sum() > 20  # in the legend


def test_with_matplotlib_the_charts_are_png_and_reproducible_svg_with_their_text(tmp_path):
    pytest.importorskip("matplotlib")
    import xml.etree.ElementTree as ET

    import cv2

    from benchmarks.plots import write_horizon_plot

    records = [record("fiptr-cameras", [0.6, 0.4, 0.2]), record("constant-velocity", [1.0, 0.9, 0.8])]
    assert write_horizon_plot(tmp_path, records) == tmp_path / "horizon.png"
    first = (tmp_path / "horizon.svg").read_bytes()
    png = cv2.imread(str(tmp_path / "horizon.png"))
    assert png is not None and png.shape[1] > 1000  # 150 dpi
    texts = {t.text for t in ET.fromstring(first).iter() if t.tag.endswith("text")}
    assert {"fiptr-cameras", "constant-velocity", "VPQ far (%)"} <= texts
    write_horizon_plot(tmp_path, records)
    assert (tmp_path / "horizon.svg").read_bytes() == first


def test_without_matplotlib_the_opencv_drawings_stay(tmp_path, monkeypatch):
    from benchmarks import figures
    from benchmarks.plots import write_horizon_plot

    monkeypatch.setattr(figures, "have_matplotlib", lambda: False)
    assert write_horizon_plot(tmp_path, [record("a", [0.5, 0.4])]) == tmp_path / "horizon.png"
    assert (tmp_path / "horizon.png").exists() and not (tmp_path / "horizon.svg").exists()


def test_the_learning_curves_of_a_run_folder(tmp_path, capsys, matplotlib):
    import json

    from benchmarks.plots import main

    run = tmp_path / "my-run"
    run.mkdir()
    rows: list[dict[str, object]] = [
        {"step": s, "loss": 10 / s, "grad_norm": 1.0, "elapsed_s": 2.0 * s} for s in range(1, 41)
    ]
    rows += [{"step": s, "split": "val", "loss": 9 / s, "iou_near": 0.01 * s, "iou_far": 0.005 * s,
              "vpq_near": 0.008 * s, "vpq_far": 0.004 * s} for s in (20, 40)]  # fmt: skip
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert main([str(run)]) == 0
    wrote = {line.removeprefix("wrote ") for line in capsys.readouterr().out.splitlines()}
    assert wrote == {str(run / "curves.png")} | ({str(run / "curves.svg")} if matplotlib else set())
    assert all(Path(p).stat().st_size > 1000 for p in wrote)
    with pytest.raises(SystemExit):
        main([str(tmp_path)])  # neither a suite nor a run folder


def write_run(run, val_steps, minutes_per_step, resume_at=None, vpq=lambda s: 0.01 * s):
    """A metrics.jsonl of 10-step logs; elapsed_s restarts at `resume_at` as a resumed run's does."""
    import json

    run.mkdir(parents=True)
    rows, start = [], 0
    for s in range(10, 101, 10):
        if s == resume_at:
            start = s - 10
        rows.append({"step": s, "loss": 1.0, "grad_norm": 1.0, "elapsed_s": 60 * minutes_per_step * (s - start)})
        if s in val_steps:
            rows.append({"step": s, "split": "val", "iou_near": 0.5, "iou_far": 0.4, "vpq_near": vpq(s),
                         "vpq_far": vpq(s) / 2})  # fmt: skip
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_validations_are_placed_at_the_training_minutes_they_were_reached_across_resumes(tmp_path):
    from benchmarks.curves import against_minutes, read_curve

    write_run(tmp_path / "a", (50, 100), 0.1, resume_at=60)
    c = read_curve(tmp_path / "a")
    assert c["val_minutes"] == pytest.approx([5.0, 10.0]) and c["minutes"] == pytest.approx(10.0)
    write_run(tmp_path / "b", (50, 100), 0.3, vpq=lambda s: 0.02 * s)
    series = against_minutes({"e": [c, read_curve(tmp_path / "b")]}, "vpq_near")
    assert series["e"][0] == pytest.approx([10.0, 20.0])  # the mean over the runs: (5 + 15) / 2, (10 + 30) / 2
    assert series["e"][1] == pytest.approx([75.0, 150.0])


def test_a_learning_curve_leaves_out_the_validation_on_another_number_of_samples():
    from benchmarks.curves import against_minutes

    val = [{"step": s, "split": "val", "vpq_near": v, "samples": n} for s, v, n in ((250, 0.4, 64), (500, 0.6, 64),
                                                                                   (750, 0.5, 272))]  # fmt: skip
    series = against_minutes({"e": [{"val": val, "val_minutes": [1.0, 2.0, 3.0]}]}, "vpq_near")
    assert series["e"] == ([1.0, 2.0], [pytest.approx(40.0), pytest.approx(60.0)])  # not the last, on all 272


def test_a_suite_report_draws_its_runs_learning_curves_against_minutes(tmp_path, matplotlib):
    import cv2

    from benchmarks.records import RunRecord
    from benchmarks.reports import write_reports
    from benchmarks.suites import SUITES

    out = tmp_path / "suite"
    write_run(out / "runs" / "fiptr-oracle-bev" / "seed0", (50, 100), 0.1)
    write_run(tmp_path / "other" / "runs" / "x" / "seed0", (50, 100), 0.2)
    metrics = {"iou_near": 0.5, "iou_far": 0.4, "vpq_near": 0.3, "vpq_far": 0.2}
    records: list[RunRecord]
    records = [{"entry": "fiptr-oracle-bev", "track": "oracle-bev", "seed": 0, "metrics": metrics,
                "train_seconds": 6000.0},  # recorded by an older clock: the report reads the run's metrics again
               {"entry": "dense-oracle-bev", "track": "oracle-bev", "seed": 0, "metrics": metrics,
                "reused_from": "other/runs/x/seed0"},
               {"entry": "static", "track": "true present", "seed": None, "metrics": metrics}]  # fmt: skip
    write_reports(out, SUITES["main"], records)
    report = (out / "RESULTS.md").read_text()
    assert "![validation VPQ against training minutes, the mean over seeds](learning.png)" in report
    seconds = [r.get("train_seconds") for r in json.loads((out / "results.json").read_text())["records"]]
    assert seconds == [pytest.approx(600.0), pytest.approx(1200.0), None]  # 100 steps at 0.1, 0.2 min; static: none
    assert "| fiptr-oracle-bev | oracle-bev | 1 | 50.0 | 40.0 | 30.0 | 20.0 | 10.0 |" in report
    img = cv2.imread(str(out / "learning.png"))
    assert img is not None and (out / "learning.svg").exists() == matplotlib
    if not matplotlib:  # both lines, in the first two series colours (BGR on disk)
        from fiptr.charts import SERIES

        for colour in SERIES[:2]:
            assert (img == colour[::-1]).all(-1).sum() > 20
