import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from simdata.config import DATA_PRESETS
from simdata.dataset import SimBEVDataset, collate
from tests.helpers import make_shard, straight_episode, write_dataset

CFG = DATA_PRESETS["tiny"]


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "ds"
    shards = [make_shard(*straight_episode(F=9)), make_shard(*straight_episode(F=8, car_speed=5.0))]
    write_dataset(root, shards, ["train", "train"], CFG)
    return root


def test_sample_keys_and_shapes(dataset_dir):
    ds = SimBEVDataset(dataset_dir, "train")
    assert len(ds) == 3 + 2
    s = ds[0]
    H = W = 80
    expected = {
        "images": ((3, 6, 3, 8, 16), torch.uint8),
        "intrinsics": ((3, 6, 3, 3), torch.float32),
        "cam2ego": ((3, 6, 4, 4), torch.float32),
        "ego_motion": ((7, 4, 4), torch.float32),
        "depth": ((3, 6, 8, 16), torch.float16),
        "instance": ((5, H, W), torch.int64),
        "flow": ((5, 2, H, W), torch.float32),
        "flow_mask": ((5, H, W), torch.bool),
        "boxes": ((2, 9), torch.float32),
        "labels": ((2,), torch.int64),
        "instance_ids": ((2,), torch.int64),
        "future_boxes": ((5, 2, 9), torch.float32),
        "past_instance": ((3, H, W), torch.int64),
        "drivable": ((H, W), torch.bool),
    }
    for key, (shape, dtype) in expected.items():
        assert tuple(s[key].shape) == shape, key
        assert s[key].dtype == dtype, key
    assert (s["images"] == 128).all()  # as stored: the model normalises them


def test_labels_only_mode_skips_cameras(dataset_dir):
    s = SimBEVDataset(dataset_dir, "train", cameras=False)[0]
    assert "images" not in s and "instance" in s


def test_dataloader_collates_ragged_boxes(dataset_dir):
    ds = SimBEVDataset(dataset_dir, "train")
    batch = next(iter(DataLoader(ds, batch_size=4, collate_fn=collate)))
    assert batch["images"].shape[0] == 4
    assert isinstance(batch["boxes"], list) and len(batch["boxes"]) == 4
    assert batch["instance"].shape == (4, 5, 80, 80)


def test_augmentation_is_seeded_and_changes_only_images(dataset_dir):
    plain = SimBEVDataset(dataset_dir, "train")[1]
    a = SimBEVDataset(dataset_dir, "train", augment=True, seed=5)
    b = SimBEVDataset(dataset_dir, "train", augment=True, seed=5)
    assert torch.equal(a[1]["images"], b[1]["images"])
    assert not torch.equal(a[1]["images"], plain["images"])
    assert a[1]["images"].dtype == torch.uint8  # rounded back: the model normalises every sample alike
    # grey 128 with brightness +-20, contrast around the mean (a no-op on a flat grey) and noise of 3 levels
    jitter = a[1]["images"].float() - plain["images"].float()
    assert jitter.abs().max() <= 20 + 6 * 3 and 1.0 < jitter.std() < 20
    a.set_epoch(1)
    assert not torch.equal(a[1]["images"], b[1]["images"])
    assert torch.equal(a[1]["instance"], plain["instance"])


def test_unknown_split_and_out_of_range_index(dataset_dir):
    with pytest.raises(ValueError, match="split"):
        SimBEVDataset(dataset_dir, "training")
    with pytest.raises(IndexError):
        SimBEVDataset(dataset_dir, "train")[99]
    assert len(SimBEVDataset(dataset_dir, "test")) == 0
    assert np.isfinite(SimBEVDataset(dataset_dir, "train")[0]["boxes"].numpy()).all()


def test_a_sample_holds_its_own_window_of_camera_frames(tmp_path):
    arrays = make_shard(*straight_episode(F=9))
    frame_of = np.arange(9, dtype=np.uint8)[:, None, None, None, None]  # each frame its own grey level
    arrays["images"] = np.broadcast_to(frame_of * 20, arrays["images"].shape).copy()
    arrays["depth"] = np.broadcast_to(frame_of[:, 0].astype(np.float16), arrays["depth"].shape).copy()
    write_dataset(tmp_path / "ds", [arrays], ["train"], CFG)
    ds = SimBEVDataset(tmp_path / "ds", "train")
    for i in range(len(ds)):
        _, present = ds.window(i)
        s = ds[i]
        assert s["images"][:, 0, 0, 0, 0].tolist() == [20 * t for t in range(present - 2, present + 1)]
        assert s["depth"][:, 0, 0, 0].tolist() == [float(t) for t in range(present - 2, present + 1)]
