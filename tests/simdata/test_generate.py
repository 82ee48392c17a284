"""The generator end to end on the tiny preset: determinism, labels against the simulator's state, demo."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from fiptr.baselines.reference import build_reference_predictor
from fiptr.cli import main
from fiptr.evaluate import evaluate
from simdata.cameras import build_rig
from simdata.config import DATA_PRESETS
from simdata.dataset import SimBEVDataset
from simdata.generate import generate_dataset, plan_episodes, scenario_sequence, visible_pixels
from simdata.geometry import box_corners, invert_pose, transform_boxes
from simdata.sample import frame_slice
from simdata.storage import dataset_digest, load_shard, read_manifest
from tests.helpers import blas_env

CFG = dataclasses.replace(
    DATA_PRESETS["tiny"], episodes=3, sim=dataclasses.replace(DATA_PRESETS["tiny"].sim, frames_per_episode=9)
)


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    root = tmp_path_factory.mktemp("gen")
    generate_dataset(CFG, root / "a", workers=1, progress=False)
    generate_dataset(CFG, root / "b", workers=2, progress=False)
    return root


def test_same_seed_gives_bit_identical_shards_and_manifest(generated):
    a, b = generated / "a", generated / "b"
    assert (a / "manifest.json").read_bytes() == (b / "manifest.json").read_bytes()
    for rec in json.loads((a / "manifest.json").read_text())["episodes"]:
        assert (a / rec["file"]).read_bytes() == (b / rec["file"]).read_bytes()


def test_the_bytes_do_not_hang_on_which_blas_kernels_the_cpu_picks(tmp_path):
    """highway-env's dynamics run through numpy's OpenBLAS, whose AVX-512 kernels round differently from the
    others: the generator simulates with the pinned kernels (simdata.blas) whatever its parent process loaded.
    On an AVX-512 CPU the two runs below differed before the pin (SkylakeX against Sandybridge kernels); elsewhere
    they agreed already, and the manifest names the core the episodes were made with."""
    from simdata.blas import PINNED_CORE, blas_core, pinnable

    digests = []
    for core in (None, "Sandybridge"):
        out = tmp_path / (core or "native")
        flags = ["--preset", "tiny", "--episodes", "3", "--set", "sim.frames_per_episode=9", "--quiet"]
        command = [sys.executable, "-m", "fiptr", "generate", "--out", str(out), *flags]
        done = subprocess.run(command, env=blas_env(core), capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]
        manifest = read_manifest(out)
        digests.append(dataset_digest(manifest))
        assert manifest["versions"]["openblas_core"] == (PINNED_CORE if pinnable() else blas_core() or "unknown")
    assert digests[0] == digests[1]


@pytest.mark.parametrize("call", ["generate_dataset(cfg, OUT, workers=2, progress=False)",
                                  "generate_dataset(cfg, OUT, workers=1, progress=False)",
                                  "export_nuscenes(DATA, OUT, progress=False)"])  # fmt: skip
def test_a_script_without_a_main_guard_gets_a_clear_error_not_a_hang(tmp_path, call):
    """Spawned workers import the script again, so without a guard each would run the call again: two workers
    always spawn; one generator worker, and the export, only where this process runs other kernels than the pin."""
    from simdata.blas import pinnable

    if "workers=2" not in call and not pinnable():
        pytest.skip("the pin does not apply on this CPU, so nothing spawns")
    cfg = dataclasses.replace(DATA_PRESETS["tiny"], episodes=2, sim=dataclasses.replace(DATA_PRESETS["tiny"].sim,
                              frames_per_episode=9))  # fmt: skip
    data = tmp_path / "data"
    if call.startswith("export"):
        generate_dataset(cfg, data, workers=1, progress=False)
    script = tmp_path / "make.py"
    script.write_text(
        "import dataclasses\n"
        "from simdata.config import DATA_PRESETS\n"
        "from simdata.generate import generate_dataset\n"
        "from simdata.nuscenes.export import export_nuscenes\n"
        "cfg = dataclasses.replace(DATA_PRESETS['tiny'], episodes=2)\n"
        f"DATA, OUT = {str(data)!r}, {str(tmp_path / 'out')!r}\n"
        f"{call}\n"
    )
    env = blas_env("Sandybridge")  # not the pinned kernels
    done = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr[-2000:]
    last = done.stderr.splitlines()[-1]
    assert last.startswith("RuntimeError: a worker process of " + call.partition("(")[0] + " died"), last
    assert 'under `if __name__ == "__main__":`' in last
    if call.startswith("export"):
        assert not (tmp_path / "out").exists()  # no worker ran the script's call through


def test_plan_mixes_scenarios_and_holds_out_val_and_test():
    specs = plan_episodes(DATA_PRESETS["tiny"])
    assert [s.seed for s in specs] == list(range(6))
    assert len({s.scenario for s in specs}) >= 4
    assert sorted(s.split for s in specs).count("train") == 4
    assert {s.split for s in specs} == {"train", "val", "test"}
    seq = scenario_sequence({"highway": 3.0, "merge": 1.0}, 8)
    assert seq.count("highway") == 6 and seq.count("merge") == 2


def test_labels_agree_with_the_simulator_state(generated):
    root = generated / "a"
    ds = SimBEVDataset(root, "train", cameras=False)
    grid = ds.grid
    checked = 0
    for i in range(len(ds)):
        record, present = ds.window(i)
        shard = load_shard(root / record["file"])
        sample = ds[i]
        sl = frame_slice(shard, present)
        world_boxes = shard["boxes"][sl]
        tracks = shard["box_track_id"][sl].tolist()
        ego_boxes = transform_boxes(invert_pose(shard["ego_pose"][present]), world_boxes)
        for k, inst_id in zip(sample["track_ids"].tolist(), sample["instance_ids"].tolist()):
            box = ego_boxes[tracks.index(k)]
            assert sample["boxes"][inst_id - 1].numpy() == pytest.approx(box.astype(np.float32), abs=1e-4)
            cells = np.argwhere(sample["instance"][0].numpy() == inst_id)  # (row, col)
            if len(cells) == 0:
                continue  # fully overdrawn by an overlapping (crashed) vehicle
            xy = grid.cell_to_ego(cells[:, ::-1])
            corners = box_corners(box[None])[0]
            assert (xy >= corners.min(0) - 1e-6).all() and (xy <= corners.max(0) + 1e-6).all()
            checked += 1
    assert checked > 10


def test_visible_pixels_is_the_most_any_one_camera_shows():
    cams = np.zeros((6, 4, 5), dtype=np.int32)  # 0 = no vehicle
    cams[0, :2, :2] = 7  # track 7: 4 pixels in camera 0 and 6 in camera 3, so 6
    cams[3, 1:, 4] = 7
    cams[3, 0, :3] = 7
    cams[5, 3, :] = 2  # track 2: 5 pixels in camera 5 alone
    assert visible_pixels(cams, np.array([7, 2, 9])).tolist() == [6, 5, 0]  # track 9 is hidden
    assert visible_pixels(cams, np.array([], dtype=np.int64)).tolist() == []


def test_visible_pixels_and_depth_agree_with_the_rendered_images(generated):
    root = generated / "a"
    rec = json.loads((root / "manifest.json").read_text())["episodes"][0]
    shard = load_shard(root / rec["file"])
    rig = build_rig(CFG.camera)
    f = 4
    sl = frame_slice(shard, f)
    tracks = shard["box_track_id"][sl]
    # counted here pixel by pixel, not by the generator's visible_pixels: the most any one camera shows of each
    by_hand = [max(int((shard["camera_instance"][f, cam] == k).sum()) for cam in range(6)) for k in tracks]
    assert shard["box_visible_px"][sl].tolist() == by_hand and max(by_hand) > 0
    ego_boxes = transform_boxes(invert_pose(shard["ego_pose"][f]), shard["boxes"][sl])
    seen = 0
    for cam in range(6):
        ids = shard["camera_instance"][f, cam]
        depth = shard["depth"][f, cam].astype(np.float32)
        for k, box in zip(tracks, ego_boxes):
            mask = ids == k
            if mask.sum() < 3:
                continue
            # every pixel of a vehicle lies between its nearest and farthest corner depth in this camera
            corners = np.concatenate([np.c_[box_corners(box[None])[0], np.full(4, z)] for z in (0.0, box[5])])
            _, z, _ = rig.project(corners)
            assert depth[mask].min() >= z[cam].min() - 0.1
            assert depth[mask].max() <= z[cam].max() + 0.1
            seen += 1
    assert seen > 0


def test_static_scores_one_at_t0_and_constant_velocity_beats_it_later(generated):
    ds = SimBEVDataset(generated / "a", "train", cameras=False)
    static = evaluate(ds, build_reference_predictor("static", grid=ds.grid, dt_s=0.5), ds.grid, progress=False)
    cv = evaluate(ds, build_reference_predictor("constant-velocity", grid=ds.grid, dt_s=0.5), ds.grid, progress=False)
    assert static["per_frame"]["0"]["iou_far"] == 1.0 and static["per_frame"]["0"]["vpq_far"] == 1.0
    assert cv["per_frame"]["0"]["vpq_far"] == 1.0
    assert cv["per_frame"]["4"]["vpq_far"] > static["per_frame"]["4"]["vpq_far"]


def test_demo_runs_end_to_end(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--workers", "1", "--steps", "2"]) == 0
    out = capsys.readouterr().out
    assert "constant-velocity" in out
    result = json.loads((tmp_path / "demo" / "eval_static.json").read_text())
    assert result["per_frame"]["0"]["vpq_near"] == 1.0
    assert (tmp_path / "demo" / "sample.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "demo" / "eval_fiptr.json").read_text())["samples"] == result["samples"]
