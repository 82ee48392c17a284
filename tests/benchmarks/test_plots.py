"""The horizon curves average the per-frame metrics over seeds; the plot draws one line per entry."""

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


@pytest.mark.parametrize("matplotlib", [True, False])
def test_the_learning_curves_of_a_run_folder(tmp_path, monkeypatch, capsys, matplotlib):
    import json

    from benchmarks import figures
    from benchmarks.plots import main

    if matplotlib:
        pytest.importorskip("matplotlib")
    else:
        monkeypatch.setattr(figures, "have_matplotlib", lambda: False)
    run = tmp_path / "my-run"
    run.mkdir()
    rows = [{"step": s, "loss": 10 / s, "grad_norm": 1.0, "elapsed_s": 2.0 * s} for s in range(1, 41)]
    rows += [{"step": s, "split": "val", "loss": 9 / s, "iou_near": 0.01 * s, "iou_far": 0.005 * s,
              "vpq_near": 0.008 * s, "vpq_far": 0.004 * s} for s in (20, 40)]  # fmt: skip
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert main([str(run)]) == 0
    wrote = {line.removeprefix("wrote ") for line in capsys.readouterr().out.splitlines()}
    assert wrote == {str(run / "curves.png")} | ({str(run / "curves.svg")} if matplotlib else set())
    assert all(Path(p).stat().st_size > 1000 for p in wrote)
    with pytest.raises(SystemExit):
        main([str(tmp_path)])  # neither a suite nor a run folder
