"""LabelConvention against instance maps drawn by hand: FIERY's newborns and the visibility-level-1 rule."""

import numpy as np
import pytest

from simdata.config import DATA_PRESETS
from simdata.conventions import LabelConvention, counted_instances
from simdata.geometry import BEVGrid, pose_matrix
from simdata.sample import build_labels, frame_slice, seen_by_pixels
from tests.helpers import make_shard

CFG = DATA_PRESETS["tiny"]
GRID = BEVGrid.from_config(CFG.grid)  # 1.25 m cells over [-50, 50) m: 80 x 80
PRESENT = 2


def episode():
    """Ego still at the origin. Car 7 parked 20 m ahead (a target). Car 8 drives towards the ego at 10 m/s
    along y = 10 from x = 70: at t = 0..4 (frames 2..6) its centre is at x = 60, 55, 50, 45, 40, inside the
    range (x < 50) from t = 3; at t = 2 its box [48, 52] already covers grid cells."""
    poses, boxes, ids = [], [], []
    for f in range(9):
        poses.append(pose_matrix(0.0, 0.0, 0.0))
        parked = [20.0, 0.0, 0.8, 4.0, 2.0, 1.6, 0.0, 0.0, 0.0]
        incoming = [70.0 - 5.0 * f, 10.0, 0.8, 4.0, 2.0, 1.6, 0.0, -10.0, 0.0]
        boxes.append(np.array([parked, incoming]))
        ids.append([7, 8])
    return make_shard(poses, boxes, ids)


def cells_of(x_lo, x_hi, y_lo, y_hi):
    """(rows, cols) of the cells whose centres lie in the closed box (1.25 m cells)."""
    centres = -50 + (np.arange(80) + 0.5) * 1.25
    return np.nonzero((centres >= y_lo) & (centres <= y_hi))[0], np.nonzero((centres >= x_lo) & (centres <= x_hi))[0]


def draw(shard, convention, levels=None):
    labels = build_labels(shard, PRESENT, GRID, CFG.labels)
    level = (lambda f: levels[f]) if levels else (lambda f: np.full(2, 4))
    out = counted_instances(shard, PRESENT, GRID, CFG.labels, labels["track_ids"], convention,
                            lambda f: seen_by_pixels(shard, f, CFG.labels), level)  # fmt: skip
    return labels, out


def test_default_convention_is_the_samples_own_maps():
    shard = episode()
    labels, out = draw(shard, LabelConvention(min_visibility=1))
    assert labels["track_ids"].tolist() == [7]
    np.testing.assert_array_equal(out, labels["instance"])


def test_newborns_enter_when_their_centre_enters_the_range():
    shard = episode()
    labels, out = draw(shard, LabelConvention(newborns=True))
    assert set(np.unique(out[:3])) == {0, 1}  # t = 0..2: car 8's centre outside the range
    for t in (3, 4):
        x = 70.0 - 5.0 * (PRESENT + t)
        rows, cols = cells_of(x - 2, x + 2, 9, 11)
        assert len(rows) == 2 and len(cols) == 4  # e.g. t = 3: centres 43.125 .. 46.875 m
        expected = np.zeros((80, 80), np.int64)
        expected[np.ix_(rows, cols)] = 2  # a new id after the sample's one instance
        np.testing.assert_array_equal(np.where(out[t] == 2, 2, 0), expected)
        np.testing.assert_array_equal(np.where(out[t] == 1, 1, 0), np.where(labels["instance"][t] == 1, 1, 0))


def test_visibility_level_one_is_dropped_until_seen_better():
    shard = episode()
    levels = {f: np.array([1 if f < PRESENT + 3 else 3, 4]) for f in range(9)}  # car 7 dim until t = 3
    _, without = draw(shard, LabelConvention(min_visibility=2), levels)
    assert not (without == 1).any()  # not counted at t = 0, and no newborns
    _, newborn = draw(shard, LabelConvention(newborns=True, min_visibility=2), levels)
    assert [bool((newborn[t] == 1).any()) for t in range(5)] == [False, False, False, True, True]  # keeps its id
    levels = {f: np.array([3 if f == PRESENT else 1, 4]) for f in range(9)}  # seen at t = 0, dim afterwards
    labels, kept = draw(shard, LabelConvention(min_visibility=2), levels)
    np.testing.assert_array_equal(kept, labels["instance"])  # once counted, kept in its level-1 frames


def test_convention_values_are_checked():
    with pytest.raises(ValueError, match="1..4"):
        LabelConvention(min_visibility=5)
    assert LabelConvention().is_default and not LabelConvention(newborns=True).is_default
    assert frame_slice(episode(), 0) == slice(0, 2)
