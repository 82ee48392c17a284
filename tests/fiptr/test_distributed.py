"""Multi-process training: ranks split every global batch without overlap, and two gloo processes under
torchrun train like one process with the same global batch (batch norm and loss normalisers synchronised)."""

import json
import os
import shutil
import subprocess
import sys
from typing import Any, cast

import pytest
import torch

from fiptr.checkpoint import check_resumable
from fiptr.config import RUN_PRESETS
from fiptr.train import StepSampler
from simdata.config import DATA_PRESETS, to_dict


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from simdata.generate import generate_dataset

    root = tmp_path_factory.mktemp("dist") / "ds"
    generate_dataset(DATA_PRESETS["tiny"], root, workers=1, progress=False)
    return root


def take(sampler, k):
    it = iter(sampler)
    return [next(it) for _ in range(k)]


def test_ranks_split_each_global_batch_of_the_one_process_order():
    n, b, steps = 10, 2, 7  # 7 steps of 2 x 2 cross two epochs of 10
    single = take(StepSampler(n, batch_size=2 * b, seed=3), steps * 2 * b)
    r0 = take(StepSampler(n, batch_size=b, seed=3, rank=0, world_size=2), steps * b)
    r1 = take(StepSampler(n, batch_size=b, seed=3, rank=1, world_size=2), steps * b)
    for s in range(steps):
        assert r0[s * b : (s + 1) * b] + r1[s * b : (s + 1) * b] == single[s * 2 * b : (s + 1) * 2 * b]
    # resuming at step 4 continues both ranks where they were
    assert take(StepSampler(n, batch_size=b, seed=3, start_step=4, rank=1, world_size=2), 3 * b) == r1[4 * b :]
    with pytest.raises(ValueError, match="rank 2 out of range"):
        StepSampler(n, batch_size=b, seed=3, rank=2, world_size=2)


def test_resume_refuses_another_world_size_and_names_the_changed_field(tmp_path):
    run = RUN_PRESETS["tiny"]
    state: dict[str, Any] = {"config": to_dict(run), "world_size": 2}
    with pytest.raises(ValueError, match="2 ranks, this one has 1"):
        check_resumable(state, run, 1, tmp_path / "checkpoint.pt")
    state["config"]["train"]["lr"] = 1.0
    with pytest.raises(ValueError, match=r"train\.lr: 1\.0 there"):
        check_resumable(state, run, 2, tmp_path / "checkpoint.pt")


def train_cli(data, out, *, procs, batch_size):
    flags = ["--data", str(data), "--out", str(out), "--preset", "tiny", "--steps", "3", "--quiet"]
    for kv in (
        "train.log_every=1",
        "train.val_every=3",
        f"train.batch_size={batch_size}",
        "train.workers=0",
        "model.encoder.depth_supervision=true",  # the depth loss's normaliser is reduced too
        "model.predictor.dropout=0",
        "model.decoder.dropout=0",
    ):  # dropout draws depend on the split
        flags += ["--set", kv]  # fmt: skip
    launcher = ["-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={procs}"] if procs > 1 else []
    env = dict(os.environ, OMP_NUM_THREADS="1")
    for attempt in (1, 2):
        done = subprocess.run([sys.executable, *launcher, "-m", "fiptr", "train", *flags], env=env,
                              capture_output=True, text=True, timeout=600)  # fmt: skip
        # gloo can abort a rank as its process exits, its C++ threads outliving the interpreter (the race of
        # pytorch/pytorch#179291); seen once in about 30 runs of this test. Only that abort, only after the run
        # wrote its last validation, is tried once more: anything else, or twice, fails.
        if done.returncode == 0 or attempt == 2 or not exit_abort(done.stderr, out, steps=3):
            break
        shutil.rmtree(out)
    assert done.returncode == 0, done.stderr[-3000:]
    return [r for r in read_records(out) if "grad_norm" in r], done.stdout


def read_records(out):
    path = out / "metrics.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def exit_abort(stderr, out, *, steps):
    finished = any(r.get("split") == "val" and r["step"] == steps for r in read_records(out))
    return finished and "terminate called without an active exception" in stderr


def test_two_gloo_processes_train_like_one_with_the_same_global_batch(data, tmp_path):
    one, _ = train_cli(data, tmp_path / "one", procs=1, batch_size=2)
    two, stdout = train_cli(data, tmp_path / "two", procs=2, batch_size=1)
    assert [r["step"] for r in two] == [1, 2, 3]
    assert stdout.count("val:") == 1  # rank 0 alone reports
    # step 1 starts from the same weights: every loss term agrees to float error, the gradient norm nearly (seen:
    # terms 1e-7; grad norm 5e-5, and 1e-3 since the images are rounded to uint8 after augmentation: with the
    # forward this close, a near-tie, such as two queries' matching costs, can route a gradient elsewhere)
    for key in one[0]:
        if key.startswith("loss"):
            assert two[0][key] == pytest.approx(one[0][key], rel=1e-5), key
    assert two[0]["grad_norm"] == pytest.approx(one[0]["grad_norm"], rel=3e-3)
    # later steps drift only by rounding (Adam's first steps amplify it where gradients are near zero)
    for a, b in zip(one[1:], two[1:]):
        assert b["loss"] == pytest.approx(a["loss"], rel=5e-3)  # seen: 3e-4 at step 2, 7e-4 at step 3
    a = torch.load(tmp_path / "one" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "two" / "checkpoint.pt", weights_only=True)
    assert b["world_size"] == 2 and a["model"].keys() == b["model"].keys()  # plain keys, no DDP "module." prefix


def test_synchronised_batchnorm_keeps_the_parameters_the_optimizer_holds():
    from fiptr.distributed import CPUSyncBatchNorm, sync_batchnorm

    model = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4), torch.nn.BatchNorm2d(4))
    model[2].eval()  # a frozen one stays frozen
    before = [id(p) for p in model.parameters()]
    optimizer = torch.optim.SGD(model.parameters(), lr=0.1)  # built before the swap, as fiptr.train does
    bn = cast(torch.nn.BatchNorm2d, model[1])
    assert bn.running_mean is not None
    bn.running_mean.fill_(0.5)
    sync_batchnorm(model, torch.device("cpu"))
    assert isinstance(model[1], CPUSyncBatchNorm) and [id(p) for p in model.parameters()] == before
    assert model[1].running_mean is not None
    assert model[1].running_mean.eq(0.5).all() and model[1].training and not model[2].training
    model(torch.randn(2, 3, 5, 5)).square().mean().backward()  # one process: no all_reduce
    optimizer.step()
    assert not torch.equal(model[1].weight, torch.ones(4))  # the optimizer moved what the model uses
