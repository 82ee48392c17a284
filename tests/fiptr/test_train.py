"""fiptr train: the loop lowers the loss, writes metrics.jsonl and plain-dict checkpoints, and resumes exactly."""

import dataclasses
import json

import pytest
import torch

import fiptr.train as train_module
from fiptr.cli import main
from fiptr.config import PRESETS
from fiptr.train import load_checkpoint, lr_factor, model_from_checkpoint, train
from simdata.config import PRESETS as DATA_PRESETS


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from simdata.generate import generate_dataset

    root = tmp_path_factory.mktemp("train") / "ds"
    generate_dataset(DATA_PRESETS["tiny"], root, workers=1, progress=False)
    return root


def run_cfg(steps=6, val_every=3, input_="oracle-bev"):
    run = PRESETS["tiny"]
    model = dataclasses.replace(run.model, encoder=dataclasses.replace(run.model.encoder, input=input_))
    return dataclasses.replace(
        run, model=model, train=dataclasses.replace(run.train, steps=steps, val_every=val_every, log_every=1)
    )


def test_training_writes_metrics_and_a_weights_only_checkpoint(data, tmp_path):
    run = run_cfg(steps=4, val_every=2)
    train(run, data, tmp_path / "run", progress=False)
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    steps = [r for r in records if "loss" in r]
    assert [r["step"] for r in steps] == [1, 2, 3, 4]
    assert all(r["loss"] > 0 and "loss_mask" in r for r in steps)
    vals = [r for r in records if r.get("split") == "val"]
    assert [r["step"] for r in vals] == [2, 4] and all(0 <= r["vpq_far"] <= 1 for r in vals)
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")  # weights_only=True inside
    assert state["step"] == 4
    model, loaded = model_from_checkpoint(state)
    assert loaded == run


def test_killed_and_resumed_run_equals_an_uninterrupted_one(data, tmp_path, monkeypatch):
    run = run_cfg(steps=6, val_every=3)
    torch.manual_seed(123)  # the run must not depend on the caller's RNG
    train(run, data, tmp_path / "straight", progress=False)

    real_save = train_module.save_checkpoint

    def save_then_die(path, state):
        real_save(path, state)
        raise KeyboardInterrupt  # killed right after the first checkpoint (step 3)

    monkeypatch.setattr(train_module, "save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        train(run, data, tmp_path / "resumed", progress=False)
    monkeypatch.setattr(train_module, "save_checkpoint", real_save)
    assert load_checkpoint(tmp_path / "resumed" / "checkpoint.pt")["step"] == 3
    torch.manual_seed(999)
    train(run, data, tmp_path / "resumed", resume=True, progress=False)

    a = load_checkpoint(tmp_path / "straight" / "checkpoint.pt")["model"]
    b = load_checkpoint(tmp_path / "resumed" / "checkpoint.pt")["model"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_resume_refuses_another_config(data, tmp_path):
    train(run_cfg(steps=2, val_every=2), data, tmp_path / "run", progress=False)
    with pytest.raises(ValueError, match="another config"):
        train(run_cfg(steps=4, val_every=2), data, tmp_path / "run", resume=True, progress=False)


def test_schedule_warms_up_then_decays_to_the_floor():
    run = PRESETS["small"]
    t = run.train
    assert lr_factor(0, run) == pytest.approx(1 / 3)
    assert lr_factor(t.warmup_steps, run) == pytest.approx(1.0)
    assert lr_factor(t.steps, run) == pytest.approx(t.min_lr_ratio)
    assert lr_factor((t.steps + t.warmup_steps) // 2, run) == pytest.approx(0.5 * (1 + t.min_lr_ratio), abs=1e-3)


def test_cli_train_and_eval_a_checkpoint(data, tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["train", "--data", str(data), "--out", str(out), "--preset", "tiny", "--steps", "2", "--quiet"]
    assert main(argv + ["--set", "train.val_every=2"]) == 0
    with pytest.raises(SystemExit) as e:
        main(argv)  # the folder holds a run now
    assert e.value.code == 2 and "--resume" in capsys.readouterr().err
    assert main(["eval", "--data", str(data), "--checkpoint", str(out / "checkpoint.pt"), "--out",
                 str(out / "eval.json"), "--quiet", "--pictures", "1"]) == 0  # fmt: skip
    result = json.loads((out / "eval.json").read_text())
    assert set(result["per_frame"]) == {"0", "1", "2", "3", "4"} and result["samples"] > 0
    assert (out / "eval_sample0.png").exists()


def test_a_nan_loss_stops_the_run_and_keeps_the_last_good_checkpoint(data, tmp_path, monkeypatch):
    run = run_cfg(steps=4, val_every=2)
    real, calls = train_module.compute_losses, []

    def poisoned(*args, **kwargs):  # fine for two steps, then the loss turns NaN
        calls.append(1)
        total, terms = real(*args, **kwargs)
        return (total * float("nan") if len(calls) > 2 else total), terms

    monkeypatch.setattr(train_module, "compute_losses", poisoned)
    with pytest.raises(
        FloatingPointError, match=r"loss is nan at step 2; the last good checkpoint is .*checkpoint\.pt"
    ):
        train(run, data, tmp_path / "run", progress=False)
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert state["step"] == 2
    assert all(torch.isfinite(v).all() for v in state["model"].values() if v.is_floating_point())
