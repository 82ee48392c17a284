"""Faults of the operating system and of the data under the CLI: one line naming the path or key, exit code 2, no
traceback (unless --debug), nothing outside the given folders touched, and a rerun after the fix that just works."""

import errno
import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from fiptr.cli import main
from fiptr.errors import one_line
from simdata.config import DATA_PRESETS
from simdata.lock import FOLDER_LOCK, folder_lock, lock_held, shard_lock_name
from simdata.storage import DatasetError
from tests.helpers import make_shard, straight_dataset, straight_episode, write_dataset

GEN = ["--preset", "tiny", "--episodes", "2", "--set", "sim.frames_per_episode=8", "--quiet"]
TRAIN = ["--preset", "tiny", "--input", "oracle-bev", "--steps", "2", "--quiet"]


def run(capsys, *argv):
    """(exit code, stderr) of `fiptr ARGV` that fails (`fiptr-bench ARGV[1:]` for ARGV[0] == "bench")."""
    from benchmarks.cli import main as bench_main

    command = bench_main if argv[0] == "bench" else main
    with pytest.raises(SystemExit) as e:
        command([str(a) for a in (argv[1:] if argv[0] == "bench" else argv)])
    return e.value.code, capsys.readouterr().err.strip()


def assert_one_line(code, err, *needles):
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert str(needle) in err, err


def tree(root: Path) -> dict[str, str]:
    """Every file under root with its SHA-256: the canaries' and the datasets' state."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*"))
            if p.is_file()}  # fmt: skip


@pytest.fixture
def canaries(tmp_path):
    """Files with known checksums beside and above the folders a test gives the tools; checked at the end."""
    for where in (tmp_path / "canary.txt", tmp_path / "beside" / "canary.bin", tmp_path.parent / f"{tmp_path.name}.c"):
        where.parent.mkdir(exist_ok=True)
        where.write_bytes(os.urandom(64))
    before = {p: p.read_bytes() for p in (tmp_path / "canary.txt", tmp_path / "beside" / "canary.bin",
                                          tmp_path.parent / f"{tmp_path.name}.c")}  # fmt: skip
    yield
    assert {p: p.read_bytes() for p in before} == before
    assert sorted(p.name for p in (tmp_path / "beside").iterdir()) == ["canary.bin"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return straight_dataset(tmp_path_factory.mktemp("faults") / "ds", ["train", "val", "test"], DATA_PRESETS["tiny"])


def failing_replace(match):
    """os.replace that fails like a full disk when its target's name contains `match`."""
    real = os.replace

    def replace(src, dst, *args, **kwargs):
        if match in str(dst):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(src, dst, *args, **kwargs)

    return replace


# ---- config values ----


@pytest.mark.parametrize(
    "key, value",
    [("sim.traffic_density", "NaN"), ("sim.keyframe_s", "0"), ("sim.truck_fraction", "-0.1"),
     ("camera.mount_height_m", "1e999"), ("val_fraction", "Infinity"), ("sim.scenario_weights.highway", "-Infinity"),
     ("grid.resolution_m", "1e-320"), ("grid.x_max_m", "1e308")],
)  # fmt: skip
def test_generate_rejects_a_bad_number_before_making_anything(capsys, tmp_path, key, value):
    out = tmp_path / "d"
    code, err = run(capsys, "generate", "--out", out, "--preset", "tiny", "--set", f"{key}={value}")
    assert_one_line(code, err, key)
    assert not out.exists()  # so the corrected rerun starts cleanly


@pytest.mark.parametrize(
    "key, value",
    [("train.val_every", "0"), ("train.log_every", "-1"), ("train.lr", "NaN"), ("train.batch_size", "0"),
     ("model.decoder.queries", "0"), ("model.loss.dice", "-1"), ("model.predictor.dropout", "1.5"),
     ("train.grad_clip", "1e999"), ("model.mask_threshold", "Infinity"),
     ("model.encoder.backbone_channels", "[8,0,8,8]")],
)  # fmt: skip
def test_train_rejects_a_bad_number_before_making_anything(capsys, tmp_path, data, key, value):
    out = tmp_path / "run"
    code, err = run(capsys, "train", "--data", data, "--out", out, *TRAIN, "--set", f"{key}={value}")
    assert_one_line(code, err, key, "must be a finite number")
    assert not out.exists()


@pytest.mark.parametrize("device, needle", [("tpu", "expected cpu, cuda or cuda:N"), ("cuda:99", "cuda:99")])
def test_an_unknown_or_absent_device_is_a_flag_error(capsys, tmp_path, data, device, needle):
    code, err = run(capsys, "train", "--data", data, "--out", tmp_path / "run", *TRAIN, "--device", device)
    assert_one_line(code, err, "--device", needle)
    assert not (tmp_path / "run").exists()


# ---- the operating system ----


def test_a_full_disk_during_generate_is_one_line_and_the_rerun_finishes(capsys, tmp_path, monkeypatch, canaries):
    out = tmp_path / "d"
    monkeypatch.setattr(os, "replace", failing_replace("ep000001.npz"))
    code, err = run(capsys, "generate", "--out", out, *GEN)
    assert_one_line(code, err, out / "episodes" / "ep000001.npz", "No space left on device")
    assert not (out / "manifest.json").exists()  # nothing a later command would read as whole
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]  # no temporary file left behind
    monkeypatch.undo()
    assert main(["generate", "--out", str(out), *GEN]) == 0  # the same command resumes
    assert main(["generate", "--out", str(tmp_path / "clean"), *GEN]) == 0
    assert tree(out) == tree(tmp_path / "clean")


def test_a_full_disk_at_the_checkpoint_is_one_line_and_the_rerun_trains(capsys, tmp_path, data, monkeypatch, canaries):
    out = tmp_path / "run"
    monkeypatch.setattr(os, "replace", failing_replace("checkpoint.pt"))
    code, err = run(capsys, "train", "--data", data, "--out", out, *TRAIN)
    assert_one_line(code, err, out / "checkpoint.pt", "No space left on device")
    assert not (out / "checkpoint.pt").exists() and not [p for p in out.iterdir() if ".tmp-" in p.name]
    monkeypatch.undo()
    assert main(["train", "--data", str(data), "--out", str(out), *TRAIN]) == 0  # no --resume: nothing to resume
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "clean"), *TRAIN]) == 0

    def records(run):
        return [sorted(json.loads(line)) + [json.loads(line)["step"]] for line in (run / "metrics.jsonl").open()]

    assert records(out) == records(tmp_path / "clean")  # the failed run's records went
    assert torch.load(out / "checkpoint.pt", weights_only=True)["step"] == 2


def test_a_full_disk_at_eval_leaves_no_result(capsys, tmp_path, data, monkeypatch, canaries):
    out = tmp_path / "beside" / "r.json"
    monkeypatch.setattr(os, "replace", failing_replace("r.json"))
    code, err = run(capsys, "eval", "--data", data, "--predictor", "static", "--out", out, "--quiet")
    assert_one_line(code, err, out, "No space left on device")
    monkeypatch.undo()
    assert not out.exists()


@pytest.mark.parametrize("command", ["show", "eval", "generate", "train", "bench", "demo"])
def test_an_output_path_under_a_regular_file_names_it(capsys, tmp_path, data, command, canaries):
    blocker = tmp_path / "beside" / "canary.bin"
    out = blocker / "x"
    argv = {"show": ["show", data, "--out", out],
            "eval": ["eval", "--data", data, "--predictor", "static", "--out", out, "--quiet"],
            "generate": ["generate", "--out", out, *GEN],
            "train": ["train", "--data", data, "--out", out, *TRAIN],
            "bench": ["bench", "--suite", "speed", "--preset", "tiny", "--data", data, "--out", out, "--quiet"],
            "demo": ["demo", "--out", out, "--steps", "1"]}[command]  # fmt: skip
    code, err = run(capsys, *argv)
    assert_one_line(code, err, blocker)


@pytest.mark.parametrize("command", ["eval", "generate", "train"])
def test_an_unwritable_system_target_names_it(capsys, data, command):
    out = Path("/proc/fiptr-test-target/x")  # no file or folder can be made under /proc
    argv = {"eval": ["eval", "--data", data, "--predictor", "static", "--out", out / "r.json", "--quiet"],
            "generate": ["generate", "--out", out, *GEN],
            "train": ["train", "--data", data, "--out", out, *TRAIN]}[command]  # fmt: skip
    code, err = run(capsys, *argv)
    assert_one_line(code, err, "/proc/fiptr-test-target")


@pytest.mark.parametrize("command", ["show", "eval"])
def test_an_output_path_that_is_a_folder_is_refused(capsys, tmp_path, data, command, canaries):
    out = tmp_path / "beside"
    argv = {"show": ["show", data, "--out", out],
            "eval": ["eval", "--data", data, "--predictor", "static", "--out", out, "--quiet"]}[command]  # fmt: skip
    code, err = run(capsys, *argv)
    assert_one_line(code, err, out, "Is a directory")


@pytest.fixture
def tmpfs(tmp_path):
    """A 256 KiB tmpfs where this runner may mount one (root on Linux); skipped elsewhere."""
    where = tmp_path / "small-disk"
    where.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(where)],
                                           capture_output=True).returncode != 0:  # fmt: skip
        pytest.skip("cannot mount a tmpfs here (needs root); the patched-os.replace tests cover the same paths")
    yield where
    subprocess.run(["umount", str(where)], check=True)


def test_a_real_full_disk_and_a_read_only_one(capsys, tmp_path, data, tmpfs):
    out = tmpfs / "d"
    code, err = run(capsys, "generate", "--out", out, *GEN)  # ~1 MB of episodes into 256 KiB
    assert_one_line(code, err, "No space left on device", out)
    assert not (out / "manifest.json").exists()
    subprocess.run(["mount", "-o", "remount,size=16m", str(tmpfs)], check=True)
    assert main(["generate", "--out", str(out), *GEN]) == 0  # the rerun resumes once there is room
    subprocess.run(["mount", "-o", "remount,ro", str(tmpfs)], check=True)
    for argv, target in ((["show", data, "--out", tmpfs / "x.png"], tmpfs / "x.png"),
                         (["eval", "--data", data, "--predictor", "static", "--out", tmpfs / "r.json", "--quiet"],
                          tmpfs / "r.json"),
                         (["train", "--data", data, "--out", tmpfs / "run", *TRAIN], tmpfs / "run")):  # fmt: skip
        code, err = run(capsys, *argv)
        assert_one_line(code, err, target, "Read-only file system")


# ---- data and checkpoints ----


def flip(body: bytes) -> bytes:
    """The same length, one byte in the middle changed."""
    return body[: len(body) // 2] + bytes([body[len(body) // 2] ^ 0xFF]) + body[len(body) // 2 + 1 :]


@pytest.mark.parametrize("fault", ["truncated", "changed", "missing"])
def test_train_names_a_damaged_shard_in_one_line(capsys, tmp_path, data, fault):
    root = tmp_path / "ds"
    write_dataset(root, [make_shard(*straight_episode(F=8)) for _ in range(2)], ["train", "val"], DATA_PRESETS["tiny"])
    shard = root / "episodes" / "ep000000.npz"
    body = shard.read_bytes()
    {"truncated": lambda: shard.write_bytes(body[:-50]), "changed": lambda: shard.write_bytes(flip(body)),
     "missing": shard.unlink}[fault]()  # fmt: skip
    code, err = run(capsys, "train", "--data", root, "--out", tmp_path / "run", *TRAIN)
    assert_one_line(code, err, shard)


def test_an_error_in_a_loader_worker_is_its_own_line():
    from torch._utils import ExceptionWrapper

    try:
        raise DatasetError("ds/episodes/ep000003.npz: cannot read shard (bad CRC)")
    except DatasetError:
        wrapped = ExceptionWrapper(where="in DataLoader worker process 0")
    with pytest.raises(DatasetError) as e:
        wrapped.reraise()
    assert one_line(e.value) == "ds/episodes/ep000003.npz: cannot read shard (bad CRC)"


@pytest.fixture(scope="module")
def checkpoint(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt") / "run"
    assert main(["train", "--data", str(data), "--out", str(out), *TRAIN]) == 0
    return out / "checkpoint.pt"


@pytest.mark.parametrize("damage", ["foreign", "config", "shapes", "truncated", "no-optimizer"])
def test_a_damaged_checkpoint_is_one_line_in_eval_and_resume(capsys, tmp_path, data, checkpoint, damage):
    state = torch.load(checkpoint, weights_only=True)
    bad = tmp_path / "run" / "checkpoint.pt"
    bad.parent.mkdir()
    if damage == "foreign":
        torch.save({"weights": torch.zeros(3)}, bad)
    elif damage == "config":
        torch.save({**state, "config": {"model": {"embed_dim": "wide"}}}, bad)
    elif damage == "shapes":
        key = next(iter(state["model"]))
        torch.save({**state, "model": {**state["model"], key: torch.zeros(7, 3)}}, bad)
    elif damage == "truncated":
        bad.write_bytes(checkpoint.read_bytes()[:1000])
    else:
        torch.save({k: v for k, v in state.items() if k != "optimizer"}, bad)
    before = bad.read_bytes()
    if damage != "no-optimizer":  # eval needs only the weights
        code, err = run(capsys, "eval", "--data", data, "--checkpoint", bad, "--out", tmp_path / "r.json", "--quiet")
        assert_one_line(code, err, bad)
    code, err = run(capsys, "train", "--data", data, "--out", bad.parent, *TRAIN, "--steps", "4", "--resume")
    assert_one_line(code, err, bad)
    assert bad.read_bytes() == before


def test_debug_shows_the_traceback(capsys, tmp_path, data, monkeypatch):
    out = tmp_path / "r.json"
    monkeypatch.setattr(os, "replace", failing_replace("r.json"))
    argv = ["eval", "--data", str(data), "--predictor", "static", "--out", str(out), "--quiet"]
    with pytest.raises(OSError, match="No space left"):
        main([*argv, "--debug"])
    with pytest.raises(OSError, match="No space left"):
        main(["--debug", *argv])
    monkeypatch.setenv("FIPTR_DEBUG", "1")
    with pytest.raises(OSError, match="No space left"):
        main(argv)


# ---- two jobs on one folder ----


def test_a_second_job_on_a_folder_is_refused_with_the_holders_pid(capsys, tmp_path, data):
    out = tmp_path / "d"
    with folder_lock(out):
        for argv in (["generate", "--out", out, *GEN], ["merge", "--out", out],
                     ["train", "--data", data, "--out", out, *TRAIN]):  # fmt: skip
            code, err = run(capsys, *argv)
            assert_one_line(code, err, f"{out} is in use by another fiptr process (pid {os.getpid()})")
    assert main(["generate", "--out", str(out), *GEN]) == 0  # released: the folder is free, and no lock file stays
    assert sorted(p.name for p in out.iterdir()) == ["episodes", "manifest.json"]


def test_a_killed_job_leaves_no_lock(tmp_path):
    out = tmp_path / "d"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from simdata.lock import folder_lock\n"
                               f"with folder_lock({str(out)!r}):\n print('held', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True, cwd=Path(__file__).parents[2])  # fmt: skip
    assert holder.stdout is not None  # stdout=PIPE
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(RuntimeError, match=f"pid {holder.pid}"), folder_lock(out):
        pass
    assert lock_held(out) and lock_held(out)  # asking takes nothing
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert (out / FOLDER_LOCK).exists() and not lock_held(out)  # the kernel dropped the dead job's lock
    with folder_lock(out):  # its file is only a name
        assert lock_held(out)
    assert not lock_held(out) and not lock_held(tmp_path / "nowhere")


def test_shards_of_a_job_array_run_side_by_side_but_not_beside_a_whole_job(capsys, tmp_path):
    out = tmp_path / "d"
    with folder_lock(out, shared=True), folder_lock(out, name=shard_lock_name(0, 2)):  # shard 0/2 at work
        assert main(["generate", "--out", str(out), *GEN, "--shard", "1/2"]) == 0
        code, err = run(capsys, "generate", "--out", out, *GEN, "--shard", "0/2")  # the same shard twice
        assert_one_line(code, err, "in use by another fiptr process")
        for argv in (["generate", "--out", out, *GEN], ["merge", "--out", out]):
            code, err = run(capsys, *argv)
            assert_one_line(code, err, f"{out} is in use")
    assert main(["generate", "--out", str(out), *GEN, "--shard", "0/2"]) == 0
    assert main(["merge", "--out", str(out)]) == 0
