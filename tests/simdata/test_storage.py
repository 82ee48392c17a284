import json
import zipfile

import numpy as np
import pytest

from simdata.config import DATA_PRESETS
from simdata.dataset import SimBEVDataset
from simdata.storage import DatasetError, load_shard, sha256_file, write_npz_atomic, write_shard
from tests.helpers import make_shard, straight_episode, write_dataset


def test_npz_bytes_are_deterministic_and_round_trip(tmp_path):
    arrays = make_shard(*straight_episode())
    d1 = write_npz_atomic(tmp_path / "a.npz", arrays)
    d2 = write_npz_atomic(tmp_path / "b.npz", arrays)
    assert d1 == d2 == sha256_file(tmp_path / "a.npz")
    back = load_shard(tmp_path / "a.npz")
    assert set(back) == set(arrays)
    for k in arrays:
        assert np.array_equal(back[k], arrays[k]) and back[k].dtype == arrays[k].dtype
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary left behind


def _frames_shard(F=12):
    arrays = make_shard(*straight_episode(F=F))
    rng = np.random.default_rng(0)  # distinct frames, so a wrong frame cannot pass for the right one
    arrays["images"] = rng.integers(0, 256, arrays["images"].shape, dtype=np.uint8)
    arrays["depth"] = rng.random(arrays["depth"].shape).astype(np.float16)
    return arrays


def test_a_shard_stores_camera_arrays_per_frame_and_reads_the_frames_asked_for(tmp_path):
    arrays = _frames_shard()
    digest = write_shard(tmp_path / "a.npz", arrays)
    assert digest == write_shard(tmp_path / "b.npz", arrays) == sha256_file(tmp_path / "a.npz")
    with zipfile.ZipFile(tmp_path / "a.npz") as zf:
        names = set(zf.namelist())
    assert {f"images.{t:04d}.npy" for t in range(12)} <= names and "images.npy" not in names
    assert "ego_pose.npy" in names  # the other arrays stay whole
    whole = load_shard(tmp_path / "a.npz")
    assert set(whole) == set(arrays)
    for k in arrays:
        assert np.array_equal(whole[k], arrays[k]) and whole[k].dtype == arrays[k].dtype
    some = load_shard(tmp_path / "a.npz", ("images", "depth", "ego_pose"), frames=[5, 2, 3])
    assert np.array_equal(some["images"], arrays["images"][[5, 2, 3]])
    assert np.array_equal(some["depth"], arrays["depth"][[5, 2, 3]])
    assert np.array_equal(some["ego_pose"], arrays["ego_pose"])  # not a frame key: whole
    with pytest.raises(DatasetError, match=r"a\.npz.*frame 12 of 'images'.*holds 12"):
        load_shard(tmp_path / "a.npz", ("images",), frames=[11, 12])


def test_reading_some_frames_never_inflates_the_others(tmp_path):
    path = tmp_path / "a.npz"
    arrays = _frames_shard()
    write_shard(path, arrays)
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo("images.0009.npy")
    data = bytearray(path.read_bytes())
    data[info.header_offset + 30 + len(info.filename) + info.compress_size // 2] ^= 0xFF  # inside frame 9's data
    path.write_bytes(bytes(data))
    got = load_shard(path, ("images",), frames=[6, 7, 8])
    assert np.array_equal(got["images"], arrays["images"][6:9])
    with pytest.raises(DatasetError, match=r"a\.npz"):
        load_shard(path, ("images",), frames=[8, 9])


def test_failed_write_leaves_no_file_and_keeps_the_old_one(tmp_path):
    path = tmp_path / "a.npz"
    write_npz_atomic(path, {"x": np.arange(3)})
    before = path.read_bytes()
    with pytest.raises(ValueError):
        write_npz_atomic(path, {"x": np.arange(3), "bad": np.array([object()])})  # object arrays are refused
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz"]


@pytest.fixture
def dataset_dir(tmp_path):
    shards = [make_shard(*straight_episode(F=8)) for _ in range(3)]
    write_dataset(tmp_path / "ds", shards, ["train", "val", "test"], DATA_PRESETS["tiny"])
    return tmp_path / "ds"


def test_changed_shard_fails_its_checksum_naming_the_file(dataset_dir):
    shard = dataset_dir / "episodes" / "ep000002.npz"
    data = bytearray(shard.read_bytes())
    data[100] ^= 0xFF
    shard.write_bytes(bytes(data))
    SimBEVDataset(dataset_dir, "train")  # other splits are unaffected
    with pytest.raises(DatasetError, match=r"ep000002\.npz.*SHA-256"):
        SimBEVDataset(dataset_dir, "test")


def test_missing_and_truncated_shards_are_named(dataset_dir):
    (dataset_dir / "episodes" / "ep000001.npz").unlink()
    with pytest.raises(DatasetError, match=r"ep000001\.npz.*missing"):
        SimBEVDataset(dataset_dir, "val")
    shard = dataset_dir / "episodes" / "ep000000.npz"
    shard.write_bytes(shard.read_bytes()[:500])
    with pytest.raises(DatasetError, match=r"ep000000\.npz"):
        load_shard(shard)


def test_other_format_version_is_refused(dataset_dir):
    path = dataset_dir / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["format_version"] = 99
    path.write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="format_version.*99.*fiptr generate --out NEW_DIR --preset"):
        SimBEVDataset(dataset_dir, "train")


def test_not_a_dataset(tmp_path):
    with pytest.raises(DatasetError, match="no manifest"):
        SimBEVDataset(tmp_path, "train")


def test_the_dataset_digest_names_what_is_held_not_when_or_where():
    from simdata.storage import dataset_digest

    episodes = [{"file": f"episodes/ep{i:06d}.npz", "split": "train", "sha256": f"{i:064x}", "seed": i} for i in (0, 1)]
    manifest = {"episodes": episodes, "versions": {"numpy": "2.0"}, "generated": "today"}
    same = {**manifest, "versions": {"numpy": "2.1"}, "generated": "another machine, another day"}
    # Deliberately partial manifests (only what the digest reads, plus keys it must ignore): not a full Manifest.
    assert dataset_digest(same) == dataset_digest(manifest)  # type: ignore[arg-type]
    for change in ({"sha256": "f" * 64}, {"split": "test"}, {"file": "episodes/other.npz"}):
        changed = {**manifest, "episodes": [{**episodes[0], **change}, episodes[1]]}
        assert dataset_digest(changed) != dataset_digest(manifest)  # type: ignore[arg-type]


def _edit_manifest(root, edit):
    path = root / "manifest.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))


@pytest.mark.parametrize(
    ("name", "why"),
    [("../outside.npz", "not a relative path"), ("episodes/../../outside.npz", "not a relative path"),
     ("/etc/hostname", "not a relative path"), ("C:\\temp\\x.npz", "not a relative path"),
     ("", "expected a file name")],
)  # fmt: skip
def test_a_manifest_path_that_leaves_the_dataset_is_refused_before_anything_is_read(dataset_dir, name, why):
    canary = dataset_dir.parent / "outside.npz"
    canary.write_bytes((dataset_dir / "episodes" / "ep000000.npz").read_bytes())  # a valid shard, outside

    def edit(m):
        m["episodes"][1]["file"] = name
        m["episodes"][1]["sha256"] = sha256_file(canary)

    _edit_manifest(dataset_dir, edit)
    with pytest.raises(DatasetError, match=rf"manifest\.json: episodes\[1\]\.file .*{why}") as e:
        SimBEVDataset(dataset_dir, "test")  # any split: the manifest is checked as a whole when read
    assert len(str(e.value).splitlines()) == 1


def test_a_symlinked_shard_that_points_outside_the_dataset_is_refused(dataset_dir):
    outside = dataset_dir.parent / "elsewhere.npz"
    shard = dataset_dir / "episodes" / "ep000002.npz"
    outside.write_bytes(shard.read_bytes())
    shard.unlink()
    shard.symlink_to(outside)
    with pytest.raises(DatasetError, match=r"episodes\[2\]\.file 'episodes/ep000002\.npz' resolves outside"):
        SimBEVDataset(dataset_dir, "val")


@pytest.mark.parametrize(
    ("edit", "message"),
    [(lambda m: m.update(episodes={"a": 1}), "field 'episodes' is dict, expected a list"),
     (lambda m: m["episodes"].__setitem__(0, "ep0.npz"), r"episodes\[0\] is str, expected an object"),
     (lambda m: m["episodes"][0].pop("sha256"), r"episodes\[0\]\.sha256 is None, expected 64 hex digits"),
     (lambda m: m["episodes"][1].update(frames="8"), r"episodes\[1\]\.frames is '8', expected an integer >= 1"),
     (lambda m: m["episodes"][2].update(split="dev"), r"episodes\[2\]\.split is 'dev', expected one of train"),
     (lambda m: m["episodes"][0].update(index=-1), r"episodes\[0\]\.index is -1, expected an integer >= 0")],
)  # fmt: skip
def test_a_damaged_manifest_is_a_one_line_error_naming_the_entry(dataset_dir, edit, message):
    _edit_manifest(dataset_dir, edit)
    with pytest.raises(DatasetError, match=message) as e:
        SimBEVDataset(dataset_dir, "train")
    assert str(e.value).startswith(str(dataset_dir / "manifest.json")) and len(str(e.value).splitlines()) == 1
