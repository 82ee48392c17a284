"""`fiptr eval --video`: predicted ids take the colour of the true instance they cover, the prediction panel
differs from the ground truth exactly where the prediction does, and a video has one frame per window."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fiptr.cli import main
from fiptr.prediction_video import UNMATCHED, episode_windows, prediction_colours, window_picture
from simdata.config import DATA_PRESETS
from simdata.dataset import SimBEVDataset
from simdata.show import forward_up
from tests.helpers import make_shard, straight_episode, write_dataset

FRAMES = 10  # 3 past + 4 future frames: 10 - 7 + 1 = 4 windows an episode


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("predvideo") / "ds"
    shards = [make_shard(*straight_episode(F=FRAMES)) for _ in range(3)]
    write_dataset(root, shards, ["train", "val", "test"], DATA_PRESETS["tiny"])
    return root


def test_a_predicted_id_takes_the_colour_of_the_true_instance_it_covers_most():
    gt = np.zeros((2, 4, 6), np.int64)
    gt[:, :2, :3], gt[:, 2:, 3:] = 1, 2
    pred = np.zeros_like(gt)
    pred[:, :2, 1:5] = 5  # 4 cells a frame on true 1, 4 on no instance
    pred[:, 3, 4] = 3  # inside true 2
    pred[0, 3, 0] = 4  # on no true instance
    gt_colours = np.array([[0, 0, 0], [10, 20, 30], [40, 50, 60]], np.uint8)
    table = prediction_colours(gt, pred, gt_colours)
    assert table.shape == (6, 3) and (table[0] == 0).all()
    assert np.array_equal(table[5], gt_colours[1]) and np.array_equal(table[3], gt_colours[2])
    assert np.array_equal(table[4], UNMATCHED) and np.array_equal(table[1], UNMATCHED)  # id 1 never predicted


def test_the_prediction_panel_differs_from_the_truth_where_the_prediction_does(dataset_dir):
    ds = SimBEVDataset(dataset_dir, "test", cameras=False)
    sample = {k: v.numpy() for k, v in ds[0].items()}
    gt = sample["instance"]
    size = 360
    perfect = window_picture(sample, gt, ds.grid, ["x"], size)
    missing = gt.copy()
    missing[missing == 1] = 0  # the prediction misses instance 1
    flawed = window_picture(sample, missing, ds.grid, ["x"], size)
    left, right = slice(0, size), slice(size + 4, 2 * size + 4)
    assert np.array_equal(perfect[:, left], flawed[:, left])  # the ground-truth panel is the same
    changed = np.abs(perfect[:, right].astype(int) - flawed[:, right].astype(int)).sum(-1) > 0
    where = cv2.resize(forward_up((gt == 1).any(0).astype(np.uint8)), (size, size), interpolation=cv2.INTER_NEAREST)
    where = np.pad(where, ((perfect.shape[0] - size, 0), (0, 0)))  # the caption bar above
    assert changed.any() and not (changed & (where == 0)).any()


def test_the_eval_video_has_a_frame_per_window_of_the_episode(dataset_dir, tmp_path, capsys):
    out = tmp_path / "cv.mp4"
    main(["eval", "--data", str(dataset_dir), "--predictor", "constant-velocity", "--episode", "2", "--video",
          str(out), "--quiet"])  # fmt: skip
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    capture, frames = cv2.VideoCapture(str(out)), 0
    while capture.read()[0]:
        frames += 1
    ds = SimBEVDataset(dataset_dir, "test", cameras=False)
    assert frames == len(episode_windows(ds, 2)) == FRAMES - 7 + 1


def test_an_episode_outside_the_split_is_a_one_line_error(dataset_dir, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["eval", "--data", str(dataset_dir), "--predictor", "static", "--episode", "0", "--video",
              str(tmp_path / "v.mp4")])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "--episode 0: not in the test split" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "v.mp4").exists()
