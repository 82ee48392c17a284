from typing import Any

import numpy as np
import pytest
import torch

from fiptr.baselines.reference import build_reference_predictor
from fiptr.evaluate import evaluate
from fiptr.model.family import InstancePredictionModel
from simdata.config import DATA_PRESETS
from simdata.dataset import SimBEVDataset
from tests.helpers import make_shard, straight_episode, write_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ref") / "ds"
    write_dataset(root, [make_shard(*straight_episode(F=10, car_speed=14.0))], ["test"], DATA_PRESETS["small"])
    return SimBEVDataset(root, "test", cameras=False)


def test_static_is_perfect_at_t0_and_worse_later_for_a_moving_car(dataset):
    result = evaluate(
        dataset, build_reference_predictor("static", grid=dataset.grid, dt_s=0.5), dataset.grid, progress=False
    )
    frames = result["per_frame"]
    assert frames["0"]["iou_far"] == 1.0 and frames["0"]["vpq_far"] == 1.0
    # the car moves 7 m per frame (longer than itself): from t = 1 only the parked car still matches
    assert frames["1"]["vpq_far"] == pytest.approx(1 / (1 + 0.5 + 0.5))
    assert result["samples"] == 4


def test_constant_velocity_is_exact_for_constant_velocity_motion(dataset):
    predict = build_reference_predictor("constant-velocity", grid=dataset.grid, dt_s=0.5)
    sample = dataset[0]
    pred = predict(sample)
    assert np.array_equal(pred, sample["instance"].numpy())
    result = evaluate(dataset, predict, dataset.grid, progress=False)
    assert result["iou_far"] == 1.0 and result["vpq_far"] == 1.0 and result["vpq_near"] == 1.0


def test_occupancy_velocity_moves_each_footprint_along_its_past_centroids():
    """Hand-worked, on a 10 x 12 grid: car 1 (2 x 3 cells) moved 2 columns a frame over t = -2..0 and leaves the
    grid's edge (cut at t = 3, gone at t = 4); car 2's centroid row went 5.5, 5.5, 6.5, a least-squares 0.5 rows
    a frame, so it moves round(0.5 t) = 1, 1, 2, 2 rows; car 3 shows only at t = 0 and stands still."""
    past = np.zeros((3, 10, 12), dtype=np.int64)
    for k in range(3):
        past[k, 1:3, 2 * k : 2 * k + 3] = 1
    past[0, 5:7, 9:11] = past[1, 5:7, 9:11] = past[2, 6:8, 9:11] = 2
    past[2, 0, 9:11] = 3
    sample = {"past_instance": torch.from_numpy(past), "instance": torch.zeros(5, 10, 12, dtype=torch.int64)}
    pred = build_reference_predictor("occupancy-velocity", grid=None, dt_s=0.5)(sample)  # type: ignore[arg-type]
    want = np.zeros((5, 10, 12), dtype=np.int64)
    for t, (car1_cols, car2_rows) in enumerate([(slice(4, 7), slice(6, 8)), (slice(6, 9), slice(7, 9)),
                                                (slice(8, 11), slice(7, 9)), (slice(10, 12), slice(8, 10)),
                                                (slice(0, 0), slice(8, 10))]):  # fmt: skip
        want[t, 1:3, car1_cols] = 1
        want[t, car2_rows, 9:11] = 2
        want[t, 0, 9:11] = 3
    assert np.array_equal(pred, want)


def test_occupancy_velocity_is_exact_for_a_whole_cell_velocity_inside_the_grid(dataset):
    """The straight episode's car moves 7 cells a frame: its past footprints say so exactly."""
    predict = build_reference_predictor("occupancy-velocity", grid=dataset.grid, dt_s=0.5)
    sample = dataset[0]
    assert np.array_equal(predict(sample), sample["instance"].numpy())


def test_unknown_predictor():
    with pytest.raises(ValueError, match="unknown predictor"):
        build_reference_predictor("oracle", grid=None, dt_s=0.5)  # type: ignore[arg-type]


def test_scores_by_scenario_are_each_scenarios_samples_scored_alone(tmp_path):
    """A moving car (highway) defeats the static predictor; parked cars (roundabout) do not: the split's scores
    pool both, and each scenario's are those of a dataset of its episode alone."""
    cfg = DATA_PRESETS["small"]
    moving, parked = straight_episode(F=10, car_speed=14.0), straight_episode(F=10, car_speed=0.0)
    both = tmp_path / "both"
    write_dataset(both, [make_shard(*moving), make_shard(*parked)], ["test", "test"], cfg, ["highway", "roundabout"])
    write_dataset(tmp_path / "moving", [make_shard(*moving)], ["test"], cfg)
    ds = SimBEVDataset(both, "test", cameras=False)
    assert [ds.scenario(i) for i in range(len(ds))] == ["highway"] * 4 + ["roundabout"] * 4
    static = build_reference_predictor("static", grid=ds.grid, dt_s=0.5)
    result = evaluate(ds, static, ds.grid, progress=False)
    by = result["per_scenario"]
    assert list(by) == ["highway", "roundabout"] and by["highway"]["samples"] == by["roundabout"]["samples"] == 4
    assert by["roundabout"]["vpq_far"] == 1.0 and by["roundabout"]["iou_near"] == 1.0
    alone = evaluate(SimBEVDataset(tmp_path / "moving", "test", cameras=False), static, ds.grid, progress=False)
    assert {k: by["highway"][k] for k in ("iou_near", "iou_far", "vpq_near", "vpq_far")} == {
        k: alone[k] for k in ("iou_near", "iou_far", "vpq_near", "vpq_far")
    }
    assert by["highway"]["vpq_far"] < result["vpq_far"] < 1.0  # pooled, not an average of ratios, but between
    assert "per_frame" not in by["highway"]


class PresentRepeated(InstancePredictionModel):
    """A stand-in model whose prediction is the present frame's ground truth, repeated over the horizon."""

    def forward(self, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        return {"instance": batch["instance"]}

    def instances(self, out: dict[str, Any], threshold: float = 0.3) -> torch.Tensor:
        gt = out["instance"]
        return gt[:, :1].expand_as(gt)


def test_a_models_scores_by_scenario_do_not_depend_on_the_batch_size(tmp_path):
    from fiptr.evaluate import evaluate_model

    cfg = DATA_PRESETS["small"]
    shards = [make_shard(*straight_episode(F=10, car_speed=v)) for v in (14.0, 0.0, 7.0)]
    write_dataset(tmp_path, shards, ["val"] * 3, cfg, ["highway", "merge", "highway"])
    ds = SimBEVDataset(tmp_path, "val", cameras=False)
    model = PresentRepeated()
    runs = [evaluate_model(model, ds, batch_size=b, progress=False) for b in (3, 5, 12)]
    assert all(r["per_scenario"] == runs[0]["per_scenario"] for r in runs)
    assert runs[0]["per_scenario"]["merge"]["vpq_far"] == 1.0 and runs[0]["per_scenario"]["highway"]["samples"] == 8
    limited = evaluate_model(model, ds, batch_size=3, limit=5, progress=False)
    assert {s: r["samples"] for s, r in limited["per_scenario"].items()} == {"highway": 4, "merge": 1}


def test_the_printout_has_a_line_per_scenario_only_where_there_are_two_or_more():
    from fiptr.evaluate import format_scores

    r = {"iou_near": 0.5, "iou_far": 0.4, "vpq_near": 0.3, "vpq_far": 0.2, "samples": 6}
    assert len(format_scores("cv", {**r, "per_scenario": {"highway": r}}).splitlines()) == 1
    lines = format_scores("cv", {**r, "per_scenario": {"exit": {**r, "vpq_near": 0.9}, "highway": r}}).splitlines()
    assert len(lines) == 3 and lines[1].split(":")[0].strip() == "exit" and "VPQ near  90.0" in lines[1]
