"""The nuScenes format both ways: the export opened by nuscenes-devkit (when FIPTR_NUSCENES_PYTHON names an
interpreter that has it), the export read back against SimBEVDataset, and a hand-built folder against cells
computed by hand."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from simdata.cameras import build_rig
from simdata.config import DATA_PRESETS
from simdata.conventions import LabelConvention
from simdata.dataset import SimBEVDataset
from simdata.generate import generate_dataset
from simdata.geometry import invert_pose, transform_boxes
from simdata.nuscenes.export import export_nuscenes, scene_names
from simdata.nuscenes.reader import NuScenesDataset, TargetRule
from simdata.nuscenes.schema import (
    map_pixel_transform,
    matrix_from_quaternion,
    quaternion_from_matrix,
    quaternion_from_yaw,
    token,
    visibility_token,
)
from simdata.nuscenes.splits import MINI_TRAIN, MINI_VAL, TEST, TRAINVAL_TRAIN, TRAINVAL_VAL, official_split
from simdata.sample import frame_slice
from simdata.storage import DatasetError, episode_path, load_shard, read_manifest
from tests.helpers import blas_env

CFG = DATA_PRESETS["tiny"]
PIXEL_RULE = TargetRule(min_visibility=1, min_points=CFG.labels.min_visible_pixels)


# ---- schema: hand-computed cases ----


def test_quaternions_by_hand():
    s = np.sqrt(0.5)
    np.testing.assert_allclose(quaternion_from_yaw(np.pi / 2), [s, 0, 0, s], atol=1e-12)
    # CAM_FRONT: camera x = -ego y, y = -ego z, z = ego x; nuScenes stores about (0.5, -0.5, 0.5, -0.5) for it
    R = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], dtype=float)
    np.testing.assert_allclose(quaternion_from_matrix(R), [0.5, -0.5, 0.5, -0.5], atol=1e-12)
    # a half turn about x (w = 0: the branch that divides by the largest diagonal term)
    np.testing.assert_allclose(quaternion_from_matrix(np.diag([1.0, -1.0, -1.0])), [0, 1, 0, 0], atol=1e-12)
    rng = np.random.default_rng(0)
    for q in rng.normal(size=(20, 4)):
        q = q / np.linalg.norm(q) * np.sign(q[0])
        np.testing.assert_allclose(quaternion_from_matrix(matrix_from_quaternion(q)), q, atol=1e-9)


def test_visibility_bins_and_map_pixels():
    assert visibility_token(np.array([0.0, 0.4, 0.41, 0.6, 0.61, 0.8, 0.81, 1.0])) == list("11223344")
    A = map_pixel_transform(map_height_px=1000)  # 100 m tall at 0.1 m
    np.testing.assert_allclose(A @ [12.3, 4.5, 1.0], [123.0, 955.0, 1.0])  # col = x / res, row = H - y / res


def test_official_splits():
    assert len(TRAINVAL_VAL) == 150 and len(set(TRAINVAL_VAL)) == 150 and "scene-0003" in TRAINVAL_VAL
    assert len(set(TRAINVAL_TRAIN)) == 700 and len(set(TEST)) == 150
    assert len(set(TRAINVAL_TRAIN + TRAINVAL_VAL + TEST)) == 1000  # the devkit asserts the same of its lists
    assert set(MINI_TRAIN + MINI_VAL) <= set(TRAINVAL_TRAIN + TRAINVAL_VAL)
    scenes = {"scene-0001", "scene-0003", "scene-0061", "scene-0103"}
    assert official_split("v1.0-trainval", "train", scenes) == {"scene-0001", "scene-0061"}
    assert official_split("v1.0-trainval", "test", scenes) == {"scene-0003", "scene-0103"}
    assert official_split("v1.0-mini", "train", scenes) == {"scene-0061"}
    assert official_split("v1.0-mini", "val", scenes) == {"scene-0103"}
    with pytest.raises(DatasetError, match="splits.json"):
        official_split("v1.0-test", "train", scenes)


# ---- the export of a generated tiny dataset ----


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    root = tmp_path_factory.mktemp("nusc")
    generate_dataset(CFG, root / "data", workers=1, progress=False, preset="tiny")
    export_nuscenes(root / "data", root / "nusc", version="v1.0-mini", progress=False)
    return root / "data", root / "nusc"


def tables(nusc: Path) -> dict[str, list[dict]]:
    return {p.stem: json.loads(p.read_text()) for p in (nusc / "v1.0-mini").glob("*.json")}


def test_export_tables_and_chains(export):
    data, nusc = export
    t, manifest = tables(nusc), read_manifest(data)
    assert len(t["scene"]) == len(manifest["episodes"])
    assert len(t["sample"]) == sum(e["frames"] for e in manifest["episodes"])
    assert len(t["sample_annotation"]) == sum(e["boxes"] for e in manifest["episodes"])
    assert len(t["sample_data"]) == 7 * len(t["sample"]) == len(t["ego_pose"])
    samples = {s["token"]: s for s in t["sample"]}
    for scene in t["scene"]:
        chain, tok = [], scene["first_sample_token"]
        while tok:
            chain.append(samples[tok])
            tok = chain[-1]["next"]
        assert len(chain) == scene["nbr_samples"] and chain[-1]["token"] == scene["last_sample_token"]
        assert set(np.diff([s["timestamp"] for s in chain])) == {500_000}
        assert all(b["prev"] == a["token"] for a, b in zip(chain, chain[1:]))
    anns = {a["token"]: a for a in t["sample_annotation"]}
    for inst in t["instance"]:
        n, tok = 0, inst["first_annotation_token"]
        while tok:
            assert anns[tok]["instance_token"] == inst["token"]
            n, last, tok = n + 1, tok, anns[tok]["next"]
        assert n == inst["nbr_annotations"] and last == inst["last_annotation_token"]
    splits = json.loads((nusc / "v1.0-mini" / "splits.json").read_text())
    names = scene_names(manifest["episodes"], "v1.0-mini")
    assert {s: sorted(v) for s, v in splits.items()} == {
        s: sorted(names[e["index"]] for e in manifest["episodes"] if e["split"] == s) for s in splits
    }
    # the peers' unchanged split code (create_splits_scenes()[mini_train / mini_val]) finds train and test
    assert set(splits["train"]) == {s["name"] for s in t["scene"]} & set(MINI_TRAIN)
    assert set(splits["test"]) == {s["name"] for s in t["scene"]} & set(MINI_VAL)
    assert not set(splits["val"]) & set(MINI_TRAIN + MINI_VAL + TRAINVAL_TRAIN + TRAINVAL_VAL)
    first = t["sample_data"][0]
    assert (nusc / first["filename"]).is_file() and first["filename"].startswith("samples/CAM_FRONT_LEFT/")


def test_export_annotations_are_the_shards_boxes(export):
    """The annotations of scene-0001's frame 3, moved back by the scene's offset (read from the ego pose), are
    the shard's boxes: centre, size as (w, l, h), yaw; num_lidar_pts the visible pixels."""
    data, nusc = export
    t = tables(nusc)
    record = read_manifest(data)["episodes"][0]
    shard = load_shard(episode_path(data, record), ("ego_pose", "boxes", "box_track_id", "box_visible_px",
                                                    "frame_offsets"))  # fmt: skip
    f, name = 3, scene_names(read_manifest(data)["episodes"], "v1.0-mini")[record["index"]]
    ego = {e["token"]: e for e in t["ego_pose"]}[token("ego_pose", name, f, "LIDAR_TOP")]
    offset = np.array(ego["translation"][:2]) - shard["ego_pose"][f][:2, 3]
    anns = {a["token"]: a for a in t["sample_annotation"]}
    sl = frame_slice(shard, f)
    for box, track, px in zip(shard["boxes"][sl], shard["box_track_id"][sl], shard["box_visible_px"][sl]):
        a = anns[token("sample_annotation", name, int(track), f)]
        np.testing.assert_allclose(np.array(a["translation"][:2]) - offset, box[:2], atol=1e-9)
        np.testing.assert_allclose(a["size"], [box[4], box[3], box[5]])
        R = matrix_from_quaternion(a["rotation"])
        assert np.isclose(np.arctan2(R[1, 0], R[0, 0]), box[6], atol=1e-9)
        assert a["num_lidar_pts"] == px


def test_export_refuses_a_folder_in_use(export, tmp_path):
    data, _ = export
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not an empty folder"):
        export_nuscenes(data, tmp_path / "out", version="v1.0-mini", progress=False)
    assert (tmp_path / "out" / "keep.txt").read_text() == "mine"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no partial folder left beside it
    with pytest.raises(ValueError, match="--version"):
        export_nuscenes(data, tmp_path / "new", version="v2.0", progress=False)
    bad = tmp_path / "bad"  # a copy whose last shard is corrupt: the export fails midway and leaves nothing
    shutil.copytree(data, bad)
    last = read_manifest(bad)["episodes"][-1]
    episode_path(bad, last).write_bytes(b"not a shard")
    with pytest.raises(DatasetError, match="SHA-256"):
        export_nuscenes(bad, tmp_path / "half", version="v1.0-mini", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad", "out"]
    many = [{"index": i, "split": "train"} for i in range(9)]  # v1.0-mini has 8 train scene names
    with pytest.raises(ValueError, match="v1.0-trainval"):
        scene_names(many, "v1.0-mini")
    assert len(set(scene_names(many, "v1.0-trainval").values())) == 9


@pytest.mark.skipif(not os.environ.get("FIPTR_NUSCENES_PYTHON"), reason="FIPTR_NUSCENES_PYTHON (an interpreter "
                    "with nuscenes-devkit) is not set")  # fmt: skip
def test_nuscenes_devkit_opens_the_export(export):
    data, nusc = export
    script = Path(__file__).with_name("nuscenes_devkit_check.py")
    out = subprocess.run([os.environ["FIPTR_NUSCENES_PYTHON"], str(script), "v1.0-mini", str(nusc)],
                         capture_output=True, text=True, cwd="/", timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    found = json.loads(out.stdout)
    manifest = read_manifest(data)
    assert found["problems"] == []
    assert found["counts"]["scene"] == len(manifest["episodes"])
    assert found["counts"]["sample_annotation"] == sum(e["boxes"] for e in manifest["episodes"])
    assert found["channels"] == sorted([*build_rig(CFG.camera).names, "LIDAR_TOP"])
    assert found["lidar_calibrations"] == [[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]
    assert found["ego_on_road"] == 1.0 and 3.0 < found["median_speed"] < 30.0
    assert set(found["categories"]) <= {"vehicle.car", "vehicle.truck", "vehicle.bus.rigid"}
    rig = build_rig(CFG.camera)
    np.testing.assert_allclose(found["cam_front_intrinsic"], rig.K[1])
    # the devkit's camera-frame boxes (through its ego pose and calibration) are ours through the rig
    record = manifest["episodes"][0]
    shard = load_shard(episode_path(data, record), ("ego_pose", "boxes", "box_track_id", "frame_offsets"))
    sl = frame_slice(shard, 0)
    ego_boxes = transform_boxes(invert_pose(shard["ego_pose"][0]), shard["boxes"][sl])
    name = scene_names(manifest["episodes"], "v1.0-mini")[record["index"]]
    expected = {
        token("sample_annotation", name, int(k), 0): b[:3] for k, b in zip(shard["box_track_id"][sl], ego_boxes)
    }
    assert found["cam_front_boxes"]
    for tok, centre in found["cam_front_boxes"].items():
        cam = rig.ego2cam[1] @ np.append(expected[tok], 1.0)
        np.testing.assert_allclose(centre, cam[:3], atol=1e-6)


def test_reader_gives_simbev_labels_back(export):
    """Every sample of every split: the same instance maps, flow, boxes, images and cameras as SimBEVDataset
    (this project's pixel rule); velocity from prev/next annotations close to the simulator's; the drivable
    area differs only next to a road edge of one or the other (a 0.1 m map sampled at cell centres, against
    polygons filled in cells with their outlines, which also closes gaps between lane quads narrower than a cell)."""
    import scipy.ndimage as nd

    data, nusc = export
    exact = ("instance", "flow_mask", "past_instance", "labels", "instance_ids", "images")
    close = ("flow", "ego_motion", "intrinsics", "cam2ego")
    speed_errors = []
    for split in ("train", "val", "test"):
        ours, theirs = SimBEVDataset(data, split), NuScenesDataset(nusc, split, rule=PIXEL_RULE)
        assert len(ours) == len(theirs) > 0
        for i in range(len(ours)):
            a, b = ours[i], theirs[i]
            assert set(a) - set(b) == {"depth"} and set(b) <= set(a)
            for key in exact:
                assert torch.equal(a[key], b[key]), (split, i, key)
            for key in close:
                torch.testing.assert_close(a[key], b[key], atol=1e-4, rtol=0, msg=f"{split} {i} {key}")
            for key in ("boxes", "future_boxes"):
                torch.testing.assert_close(a[key][..., :7], b[key][..., :7], atol=1e-4, rtol=0, equal_nan=True)
            assert torch.equal(a["track_ids"].argsort(), b["track_ids"].argsort())  # the same order
            err = (a["future_boxes"][..., 7:] - b["future_boxes"][..., 7:]).norm(dim=-1)
            speed_errors += err[~err.isnan()].tolist()
            x, y = a["drivable"].numpy(), b["drivable"].numpy()
            edge = nd.binary_dilation((x ^ nd.binary_erosion(x)) | (y ^ nd.binary_erosion(y)))
            assert not ((x ^ y) & ~edge).any() and (x == y).mean() > 0.9
    assert np.median(speed_errors) < 0.1 and np.percentile(speed_errors, 90) < 0.5


def test_conventions_agree_on_both_readers(export):
    """FIERY's convention (newborns, no visibility level 1) draws the same maps from the shards (levels from
    pixels) as from the export (its visibility tokens), and they differ from this project's."""
    data, nusc = export
    fiery = LabelConvention(newborns=True, min_visibility=2)
    ours = SimBEVDataset(data, "train", cameras=False, convention=fiery)
    theirs = NuScenesDataset(nusc, "train", cameras=False, rule=PIXEL_RULE, convention=fiery)
    plain = SimBEVDataset(data, "train", cameras=False)
    changed = 0
    for i in range(len(ours)):
        a = ours[i]["instance"]
        assert torch.equal(a, theirs[i]["instance"]), i
        changed += not torch.equal(a, plain[i]["instance"])
    assert changed > 0


def test_peers_rule_drops_low_visibility(export):
    data, nusc = export
    t = tables(nusc)
    low = sum(a["visibility_token"] == "1" for a in t["sample_annotation"])
    assert 0 < low < len(t["sample_annotation"])  # the binning gives both kinds
    p = CFG.labels.min_visible_pixels

    def instances(rule):
        ds = NuScenesDataset(nusc, "train", cameras=False, rule=rule)
        return sum(len(ds[i]["boxes"]) for i in range(len(ds)))

    assert instances(TargetRule(min_visibility=2, min_points=p)) < instances(TargetRule(min_visibility=1, min_points=p))
    assert NuScenesDataset(nusc, "train", cameras=False).rule == PIXEL_RULE  # an export reads back by its own rule


def test_export_is_deterministic(export, tmp_path):
    data, nusc = export
    export_nuscenes(data, tmp_path / "again", version="v1.0-mini", progress=False)
    for path in sorted(nusc.rglob("*")):
        if path.is_file():
            assert path.read_bytes() == (tmp_path / "again" / path.relative_to(nusc)).read_bytes(), path


def test_the_export_does_not_hang_on_which_blas_kernels_the_cpu_picks(export, tmp_path):
    """Its rotations go through numpy's OpenBLAS (np.linalg.norm), whose AVX-512 kernels round differently: on an
    AVX-512 CPU the calibrated_sensor rows differed in the last digit before the export ran pinned (simdata.blas).
    Here the fixture's export (pinned in-process, tests/conftest.py) and two exports under other kernels agree."""
    from simdata.blas import generation_core

    data, nusc = export
    for core in (None, "Sandybridge"):
        out = tmp_path / (core or "native")
        command = [sys.executable, "-m", "fiptr", "export-nuscenes", str(data), "--out", str(out), "--version",
                   "v1.0-mini", "--quiet"]  # fmt: skip
        done = subprocess.run(command, env=blas_env(core), capture_output=True, text=True,
                              timeout=300)  # fmt: skip
        assert done.returncode == 0, done.stderr[-2000:]
        for path in sorted(nusc.rglob("*")):
            if path.is_file():
                assert path.read_bytes() == (out / path.relative_to(nusc)).read_bytes(), (core, path)
    assert json.loads((nusc / "fiptr_export.json").read_text())["openblas_core"] == generation_core()


def test_fiptr_trains_on_the_export_without_depth(export, tmp_path):
    from fiptr.config import resolve_run_config
    from fiptr.train import train

    _, nusc = export
    run = resolve_run_config("tiny", steps=4, sets=["train.val_every=4", "train.workers=0"])
    train(run, nusc, tmp_path / "run", progress=False)
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    steps = [r for r in rows if "split" not in r]
    assert steps and all(np.isfinite(r["loss"]) for r in steps) and "loss_depth" not in steps[0]
    assert (tmp_path / "run" / "checkpoint.pt").is_file()


# ---- a hand-built miniature folder ----


def write_miniature(root: Path, *, filename: str | None = None) -> None:
    """One scene of 7 keyframes. The ego stands at global (100, 200) facing +y (yaw 90 deg); one car (4 x 2 m)
    10 m ahead of it drives along +y at 2 m/s; a pedestrian and a car of visibility level 1 stand beside it. The
    map mask (200 x 400 px at 0.1 m) marks x in [95, 105) as drivable. One camera image of 200 x 100 px."""
    version = root / "v1.0-mini"
    version.mkdir(parents=True)
    (root / "samples" / "CAM_FRONT").mkdir(parents=True)
    (root / "maps").mkdir()
    import cv2

    mask = np.zeros((4000, 2000), np.uint8)  # 400 m x 200 m; row r is global y = (4000 - r) / 10
    mask[1701:2101, 950:1000] = 255  # global x in [95, 100), y in [190, 230)
    cv2.imwrite(str(root / "maps" / "m.png"), mask)
    image = np.zeros((100, 200, 3), np.uint8)
    image[:50] = (255, 0, 0)  # blue sky (BGR) on top, to be cropped
    image[50:] = (0, 0, 255)
    cv2.imwrite(str(root / "samples" / "CAM_FRONT" / "f.png"), image)
    q = quaternion_from_yaw(np.pi / 2)
    rows: dict[str, list] = {k: [] for k in ("scene", "sample", "sample_data", "ego_pose", "sample_annotation",
                                             "instance", "log", "map")}  # fmt: skip
    rows["category"] = [{"token": "c", "name": "vehicle.car"}, {"token": "p", "name": "human.pedestrian.adult"}]
    rows["sensor"] = [{"token": f"s{c}", "channel": c, "modality": "camera"} for c in build_rig(CFG.camera).names]
    rows["sensor"].append({"token": "slidar", "channel": "LIDAR_TOP", "modality": "lidar"})
    K = [[100.0, 0.0, 100.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]]
    front = {"translation": [0, 0, 1.5], "rotation": [0.5, -0.5, 0.5, -0.5], "camera_intrinsic": K}
    rows["calibrated_sensor"] = [{"token": f"k{s['channel']}", "sensor_token": s["token"], **front}
                                 for s in rows["sensor"]]  # fmt: skip
    rows["log"] = [{"token": "log", "location": "handmade"}]
    rows["map"] = [{"token": "m", "log_tokens": ["log"], "filename": "maps/m.png", "category": "semantic_prior"}]
    rows["scene"] = [{"token": "sc", "name": "scene-0061", "log_token": "log", "first_sample_token": "t0",
                      "last_sample_token": "t6", "nbr_samples": 7}]  # fmt: skip
    rows["instance"] = [{"token": "car", "category_token": "c"}, {"token": "ped", "category_token": "p"},
                        {"token": "dim", "category_token": "c"}]  # fmt: skip
    for f in range(7):
        stamp = 1_000_000 + f * 500_000
        rows["sample"].append({"token": f"t{f}", "timestamp": stamp, "scene_token": "sc",
                               "prev": f"t{f - 1}" if f else "", "next": f"t{f + 1}" if f < 6 else ""})  # fmt: skip
        for s in rows["sensor"]:
            ch = s["channel"]
            rows["ego_pose"].append({"token": f"e{f}{ch}", "translation": [100.0, 200.0, 0.0], "rotation": q,
                                     "timestamp": stamp})  # fmt: skip
            rows["sample_data"].append({
                "token": f"d{f}{ch}", "sample_token": f"t{f}", "ego_pose_token": f"e{f}{ch}", "timestamp": stamp,
                "calibrated_sensor_token": f"k{ch}", "is_key_frame": True,
                "filename": filename or "samples/CAM_FRONT/f.png"})  # fmt: skip
        for inst, xy, vis in (
            ("car", (100.0, 210.0 + f), "4"),
            ("ped", (97.0, 200.0), "4"),
            ("dim", (90.0, 200.0), "1"),
        ):
            rows["sample_annotation"].append({
                "token": f"a{inst}{f}", "sample_token": f"t{f}", "instance_token": inst, "visibility_token": vis,
                "translation": [*xy, 0.75], "size": [2.0, 4.0, 1.5], "rotation": q, "num_lidar_pts": 50,
                "num_radar_pts": 0, "prev": f"a{inst}{f - 1}" if f else "",
                "next": f"a{inst}{f + 1}" if f < 6 else ""})  # fmt: skip
    for name, table in rows.items():
        (version / f"{name}.json").write_text(json.dumps(table))


def test_reader_on_a_hand_built_folder(tmp_path):
    write_miniature(tmp_path / "mini")
    ds = NuScenesDataset(tmp_path / "mini", "train", config=CFG)
    assert len(ds) == 7 - 3 - 4 + 1  # one window: t = -2..4 over 7 keyframes
    s = ds[0]
    # tiny: 1.25 m cells over [-50, 50) m. At the present keyframe (the third) the car is 12 m ahead: it spans
    # x in [10, 14] (cell centres 10.625, 11.875, 13.125: columns 48-50) and y in [-1, 1] (rows 39-40)
    expected = np.zeros((80, 80), np.int64)
    expected[39:41, 48:51] = 1
    assert torch.equal(s["instance"][0], torch.from_numpy(expected))
    np.testing.assert_allclose(s["boxes"].numpy(), [[12, 0, 0.75, 4, 2, 1.5, 0, 2, 0]], atol=1e-5)
    np.testing.assert_allclose(s["future_boxes"][:, 0, 0].numpy(), [12, 13, 14, 15, 16], atol=1e-5)
    assert s["labels"].tolist() == [0]  # the pedestrian is no vehicle, the dim car fails the peers' rule
    # flow at t = 1: every cell of the car points one metre back along x (0.8 cells)
    fg = s["flow_mask"][1]
    np.testing.assert_allclose(s["flow"][1, 0][fg].numpy(), -0.8, atol=1e-5)
    # drivable: facing +y from (100, 200), ego y = 100 - global x in (0, 5] (rows 40-43, centres 0.625 .. 4.375)
    # and ego x = global y - 200 in [-10, 30) (columns 32-63, centres -9.375 .. 29.375)
    drivable = np.zeros((80, 80), bool)
    drivable[40:44, 32:64] = True
    np.testing.assert_array_equal(s["drivable"].numpy(), drivable)
    # the image: 200 px wide to 128 (scale 0.64, 64 rows), its top 16 rows (sky) cropped to 48
    assert s["images"].shape == (3, 6, 3, 48, 128)
    np.testing.assert_allclose(s["intrinsics"][0, 1].numpy(), [[64, 0, 64], [0, 64, 16], [0, 0, 1]], atol=1e-5)
    sky = s["images"][0, 1, 2, :16].float().mean(), s["images"][0, 1, 2, 24:].float().mean()  # blue: top rows sky
    assert sky[0] > 160 > sky[1]
    np.testing.assert_allclose(s["cam2ego"][0, 1, :3, 3].numpy(), [0, 0, 1.5], atol=1e-6)
    assert "depth" not in s


def test_reader_refuses_paths_that_leave_the_folder(tmp_path):
    write_miniature(tmp_path / "mini", filename="../../outside.png")
    ds = NuScenesDataset(tmp_path / "mini", "train", config=CFG)
    with pytest.raises(DatasetError, match="not a relative path inside"):
        ds[0]


@pytest.mark.parametrize(
    ("table", "change", "message"),
    [
        ("sample_annotation", lambda rows: rows[0].update(translation=[1.0, 2.0]), "field 'translation'"),
        ("sample_annotation", lambda rows: rows[0].update(instance_token="gone"), "instance.json does not hold"),
        ("ego_pose", lambda rows: rows[0].update(rotation=[0, 0, 0, 0]), "quaternion"),
        ("sample_annotation", lambda rows: rows[0].update(visibility_token="5"), "'1'..'4'"),
        ("sample", lambda rows: rows[3].update(next="t1"), "loops"),
    ],
)
def test_reader_refuses_broken_tables(tmp_path, table, change, message):
    write_miniature(tmp_path / "mini")
    path = tmp_path / "mini" / "v1.0-mini" / f"{table}.json"
    rows = json.loads(path.read_text())
    change(rows)
    path.write_text(json.dumps(rows))
    with pytest.raises(DatasetError, match=message) as e:
        NuScenesDataset(tmp_path / "mini", "train", config=CFG)
    assert f"{table}.json" in str(e.value)


def test_reader_refuses_a_map_outside_and_an_unknown_split_scene(tmp_path):
    write_miniature(tmp_path / "mini")
    maps = tmp_path / "mini" / "v1.0-mini" / "map.json"
    maps.write_text(maps.read_text().replace("maps/m.png", "/etc/m.png"))
    ds = NuScenesDataset(tmp_path / "mini", "train", config=CFG, cameras=False)
    with pytest.raises(DatasetError, match="map m's filename"):
        ds[0]
    (tmp_path / "mini" / "v1.0-mini" / "splits.json").write_text(json.dumps({"train": ["scene-0061", "scene-9999"]}))
    with pytest.raises(DatasetError, match="scene-9999"):
        NuScenesDataset(tmp_path / "mini", "train", config=CFG)


def test_reader_needs_a_config_for_real_nuscenes(tmp_path):
    write_miniature(tmp_path / "mini")
    with pytest.raises(ValueError, match="--preset"):
        NuScenesDataset(tmp_path / "mini", "train")


def test_train_with_a_run_config_takes_a_raw_folders_grid_from_preset(export, tmp_path, capsys, monkeypatch):
    from fiptr.cli import main
    from fiptr.config import RUN_PRESETS
    from simdata.config import to_dict

    write_miniature(tmp_path / "mini")
    (tmp_path / "run.json").write_text(json.dumps(to_dict(RUN_PRESETS["tiny"])))
    config = ["--out", str(tmp_path / "r"), "--config", str(tmp_path / "run.json")]

    def refused(*argv: str) -> str:
        with pytest.raises(SystemExit) as e:
            main(["train", *argv])
        assert e.value.code == 2
        return capsys.readouterr().err

    assert "not an export; with --config, pass --preset" in refused("--data", str(tmp_path / "mini"), *config)
    _, nusc = export  # an export carries its own grid: --preset would be ignored
    assert "--preset would be ignored" in refused("--data", str(nusc), *config, "--preset", "tiny")
    seen: dict = {}
    monkeypatch.setattr("fiptr.train.train", lambda run, data, out, **kw: seen.update(run=run, **kw) or {})
    assert main(["train", "--data", str(tmp_path / "mini"), *config, "--preset", "tiny", "--quiet"]) == 0
    assert seen["data_config"] == DATA_PRESETS["tiny"] and seen["run"] == RUN_PRESETS["tiny"]


def test_cli_export_and_eval(export, tmp_path):
    _, nusc = export
    run = [sys.executable, "-m", "fiptr"]
    scores = []
    for flags in ([], ["--newborns", "--drop-invisible"]):
        command = [*run, "eval", "--data", str(nusc), "--predictor", "constant-velocity", "--quiet", *flags]
        out = subprocess.run([*command, "--out", str(tmp_path / "cv.json")], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        scores.append(json.loads((tmp_path / "cv.json").read_text()))
    assert scores[0]["samples"] == scores[1]["samples"] > 0
    assert scores[1]["vpq_far"] < scores[0]["vpq_far"]  # newborns are what constant velocity cannot predict
    out = subprocess.run([*run, "export-nuscenes", str(nusc), "--out", str(tmp_path / "x")], capture_output=True,
                         text=True)  # fmt: skip
    assert out.returncode == 2 and "manifest" in out.stderr and len(out.stderr.strip().splitlines()) == 1
