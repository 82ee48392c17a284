"""The horizon curves average the per-frame metrics over seeds; the plot draws one line per entry."""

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
