"""fiptr train: the loop lowers the loss, writes metrics.jsonl and plain-dict checkpoints, and resumes exactly."""

import dataclasses
import errno
import json

import pytest
import torch

import fiptr.train as train_module
from fiptr.checkpoint import load_checkpoint
from fiptr.cli import main
from fiptr.config import RUN_PRESETS
from fiptr.train import lr_factor, train
from simdata.config import DATA_PRESETS


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    from simdata.generate import generate_dataset

    root = tmp_path_factory.mktemp("train") / "ds"
    generate_dataset(DATA_PRESETS["tiny"], root, workers=1, progress=False)
    return root


def run_cfg(steps=6, val_every=3, input_="oracle-bev"):
    run = RUN_PRESETS["tiny"]
    model = dataclasses.replace(run.model, encoder=dataclasses.replace(run.model.encoder, input=input_))
    return dataclasses.replace(
        run, model=model, train=dataclasses.replace(run.train, steps=steps, val_every=val_every, log_every=1)
    )


def test_training_lowers_the_loss_and_writes_metrics_and_a_weights_only_checkpoint(data, tmp_path):
    run = run_cfg(steps=30, val_every=15)
    train(run, data, tmp_path / "run", progress=False)
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    steps = [r for r in records if "grad_norm" in r]
    assert [r["step"] for r in steps] == list(range(1, 31))
    assert all(r["loss"] > 0 and "loss_mask" in r for r in steps)
    first, last = (sum(r["loss"] for r in part) / 5 for part in (steps[:5], steps[-5:]))
    assert last < 0.8 * first, (first, last)  # 0.72 on the machine that set it
    vals = [r for r in records if r.get("split") == "val"]
    assert [r["step"] for r in vals] == [15, 30] and all(0 <= r["vpq_far"] <= 1 for r in vals)
    # the validation loss, beside the training loss: the same terms, weighted the same way
    assert all(r["loss"] > 0 and r.keys() >= steps[0].keys() - {"grad_norm", "lr", "samples_per_s", "elapsed_s"}
               for r in vals)  # fmt: skip
    ckpt = load_checkpoint(tmp_path / "run" / "checkpoint.pt")  # weights_only=True inside
    assert ckpt.step == 30 and ckpt.run == run
    model = ckpt.model()
    assert not model.training and all(torch.equal(v, ckpt.weights[k]) for k, v in model.state_dict().items())


def losses_by_step(run_dir):
    records = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    return [(r["step"], r["loss"], r["grad_norm"]) for r in records if "grad_norm" in r]


@pytest.mark.parametrize("kill_at", ["after_checkpoint", "between_checkpoints"])
def test_killed_and_resumed_run_equals_an_uninterrupted_one(data, tmp_path, monkeypatch, kill_at):
    run = run_cfg(steps=6, val_every=3)
    torch.manual_seed(123)  # the run must not depend on the caller's RNG
    train(run, data, tmp_path / "straight", progress=False)

    if kill_at == "after_checkpoint":
        real_save = train_module.save_checkpoint

        def save_then_die(path, state):
            real_save(path, state)
            raise KeyboardInterrupt  # killed right after the first checkpoint (step 3)

        monkeypatch.setattr(train_module, "save_checkpoint", save_then_die)
    else:
        real_losses, calls = train_module.compute_losses, []

        def die_at_step_5(*args, **kwargs):
            calls.append(1)
            if len(calls) == 5:  # steps 4 is logged, 5 dies before its update: 2 steps past the checkpoint
                raise KeyboardInterrupt
            return real_losses(*args, **kwargs)

        monkeypatch.setattr(train_module, "compute_losses", die_at_step_5)
    with pytest.raises(KeyboardInterrupt):
        train(run, data, tmp_path / "resumed", progress=False)
    monkeypatch.undo()
    assert load_checkpoint(tmp_path / "resumed" / "checkpoint.pt").step == 3
    torch.manual_seed(999)
    train(run, data, tmp_path / "resumed", resume=True, progress=False)

    a = load_checkpoint(tmp_path / "straight" / "checkpoint.pt").weights
    b = load_checkpoint(tmp_path / "resumed" / "checkpoint.pt").weights
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # every step logged once, with the uninterrupted run's numbers (step 4's first record was dropped)
    assert losses_by_step(tmp_path / "resumed") == losses_by_step(tmp_path / "straight")


def test_resume_refuses_another_config(data, tmp_path):
    train(run_cfg(steps=2, val_every=2), data, tmp_path / "run", progress=False)
    with pytest.raises(ValueError, match="another config"):
        train(run_cfg(steps=4, val_every=2), data, tmp_path / "run", resume=True, progress=False)


def test_resume_accepts_a_checkpoint_written_before_a_config_field_was_added(tmp_path):
    from fiptr.checkpoint import check_resumable
    from simdata.config import to_dict

    run = run_cfg()
    old = to_dict(run)
    del old["model"]["dense"], old["model"]["predictor"]["kind"]  # fields added later, at their defaults
    check_resumable({"config": old}, run, 1, tmp_path / "c.pt")
    old["model"]["embed_dim"] = 7
    with pytest.raises(ValueError, match="model.embed_dim: 7 there"):
        check_resumable({"config": old}, run, 1, tmp_path / "c.pt")


def test_schedule_warms_up_then_decays_to_the_floor():
    run = RUN_PRESETS["small"]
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
    from simdata.storage import read_manifest  # a video of a test episode's predictions, from the checkpoint

    episode = next(r["index"] for r in read_manifest(data)["episodes"] if r["split"] == "test")
    assert main(["eval", "--data", str(data), "--checkpoint", str(out / "checkpoint.pt"), "--episode", str(episode),
                 "--video", str(out / "test.mp4"), "--quiet"]) == 0  # fmt: skip
    assert f"wrote {out / 'test.mp4'}" in capsys.readouterr().out and (out / "test.mp4").stat().st_size > 0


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
    ckpt = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert ckpt.step == 2
    assert all(torch.isfinite(v).all() for v in ckpt.weights.values() if v.is_floating_point())


def test_an_infinite_loss_stops_the_run_too(data, tmp_path, monkeypatch):
    real = train_module.compute_losses
    monkeypatch.setattr(train_module, "compute_losses", lambda *a, **k: (real(*a, **k)[0] * float("inf"), {}))
    with pytest.raises(FloatingPointError, match="loss is inf at step 0"):
        train(run_cfg(steps=2, val_every=2), data, tmp_path / "run", progress=False)


def test_a_checkpoint_write_that_fails_half_way_keeps_the_old_one(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    train_module.save_checkpoint(path, {"step": 1})
    real_save = torch.save

    def half_then_fail(obj, f):
        real_save(obj, f)
        f.truncate(10)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", half_then_fail)
    with pytest.raises(OSError, match="No space") as e:
        train_module.save_checkpoint(path, {"step": 2})
    assert e.value.filename == str(path)  # the checkpoint's name, not the temporary one
    assert torch.load(path, weights_only=True) == {"step": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]  # no temporary left behind


def test_damaged_or_foreign_checkpoints_are_named(data, tmp_path, capsys):
    run_dir = tmp_path / "run"
    train(run_cfg(steps=2, val_every=2), data, run_dir, progress=False)
    good = (run_dir / "checkpoint.pt").read_bytes()
    cases = {
        "truncated.pt": (good[: len(good) // 2], "not a readable fiptr checkpoint"),
        "foreign.pt": (None, "not a fiptr checkpoint .no 'config' entry"),
    }
    torch.save({"model": {}}, tmp_path / "foreign.pt")
    (tmp_path / "truncated.pt").write_bytes(cases["truncated.pt"][0])
    for name, (_, message) in cases.items():
        with pytest.raises(ValueError, match=message):
            load_checkpoint(tmp_path / name)
        with pytest.raises(SystemExit):
            main(["eval", "--data", str(data), "--checkpoint", str(tmp_path / name), "--out", str(tmp_path / "e.json")])
        err = capsys.readouterr().err
        assert name in err and "--checkpoint" in err
    # a checkpoint of another grid: named field, both values
    state = load_checkpoint(run_dir / "checkpoint.pt").state
    state["data_config"]["grid"]["resolution_m"] = 0.5
    torch.save(state, tmp_path / "grid.pt")
    with pytest.raises(SystemExit):
        main(
            ["eval", "--data", str(data), "--checkpoint", str(tmp_path / "grid.pt"), "--out", str(tmp_path / "e.json")]
        )
    assert "another grid" in capsys.readouterr().err
    # weights that do not fit the config
    state = load_checkpoint(run_dir / "checkpoint.pt").state
    state["config"]["model"]["embed_dim"] = 16
    torch.save(state, tmp_path / "narrow.pt")
    with pytest.raises(ValueError, match="narrow.pt: the checkpoint's weights do not fit its config"):
        load_checkpoint(tmp_path / "narrow.pt").model()
    # a checkpoint of the model before its box centres were coded in metres: the same config, other weights
    state = load_checkpoint(run_dir / "checkpoint.pt").state
    del state["model_revision"]
    torch.save(state, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="model revision 1, whose weights mean something else than revision 2"):
        load_checkpoint(tmp_path / "old.pt")


def test_patience_stops_at_the_plateau_and_a_resumed_run_remembers_the_best(data, tmp_path, monkeypatch):
    # validation VPQ (mean of near and far) by step: best at step 2, then no gain
    vpq = {1: 0.1, 2: 0.3, 3: 0.3, 4: 0.2, 5: 0.9}
    real = train_module.evaluate_model

    def scripted(model, dataset, **kwargs):
        result = real(model, dataset, **{**kwargs, "limit": 1})
        step = len(calls) + 1
        calls.append(step)
        return {**result, "vpq_near": vpq[step], "vpq_far": vpq[step]}

    calls: list[int] = []
    monkeypatch.setattr(train_module, "evaluate_model", scripted)
    run = run_cfg(steps=5, val_every=1)
    run = dataclasses.replace(run, train=dataclasses.replace(run.train, patience=2))
    train(run, data, tmp_path / "run", progress=False)
    records = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert records[-1] == {"step": 4, "stopped": "plateau", "best": {"step": 2, "score": 0.3}}
    assert max(r["step"] for r in records if "grad_norm" in r) == 4  # step 5 (and its 0.9) never came
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt").best == {"step": 2, "score": 0.3}

    # a run killed after step 3's checkpoint resumes with the best of step 2 and stops at step 4 all the same
    calls.clear()
    short = dataclasses.replace(run, train=dataclasses.replace(run.train, patience=0))
    monkeypatch.setattr(train_module, "check_resumable", lambda *a: None)  # patience 0 -> 2 is the only change
    train(dataclasses.replace(short, train=dataclasses.replace(short.train, steps=3)), data, tmp_path / "again",
          progress=False)  # fmt: skip
    calls[:] = [1, 2, 3]
    train(run, data, tmp_path / "again", resume=True, progress=False)
    records = [json.loads(line) for line in (tmp_path / "again" / "metrics.jsonl").read_text().splitlines()]
    assert records[-1]["stopped"] == "plateau" and records[-1]["step"] == 4


@pytest.mark.parametrize("input_", ["oracle-bev", "cameras"])
def test_the_fast_step_options_train_the_same_run_as_the_plain_step(data, tmp_path, input_):
    """channels-last convolutions and the fused AdamW change how the step runs, not what it computes."""
    fast = run_cfg(steps=4, val_every=4, input_=input_)
    assert fast.train.channels_last and fast.train.fused_adamw  # the defaults
    plain = dataclasses.replace(fast, train=dataclasses.replace(fast.train, channels_last=False, fused_adamw=False))
    train(fast, data, tmp_path / "fast", progress=False)
    train(plain, data, tmp_path / "plain", progress=False)
    a, b = losses_by_step(tmp_path / "fast"), losses_by_step(tmp_path / "plain")
    assert [s for s, *_ in a] == [s for s, *_ in b] == [1, 2, 3, 4]
    for (_, loss_a, _), (_, loss_b, _) in zip(a, b):
        assert loss_a == pytest.approx(loss_b, rel=1e-3)  # seen 2e-5
    # Adam turns rounding-level gradient differences of near-zero gradients into whole updates, so the weights
    # agree to within the few steps' reach (lr x steps), not to rounding. The first step's gradient is of the
    # same weights, so it agrees to rounding; later ones are of weights that differ within that reach (on the
    # camera track with two threads, 0.03 % at step 2 and 1.0 % at step 4)
    assert a[0][2] == pytest.approx(b[0][2], rel=1e-3)  # seen 2e-5
    for (_, _, grad_a), (_, _, grad_b) in zip(a[1:], b[1:]):
        assert grad_a == pytest.approx(grad_b, rel=5e-2)
    reach = fast.train.lr * 4
    wa = load_checkpoint(tmp_path / "fast" / "checkpoint.pt").weights
    wb = load_checkpoint(tmp_path / "plain" / "checkpoint.pt").weights
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=1e-3, atol=reach, msg=k)


def test_auto_precision_is_decided_once_and_kept_by_a_resumed_run(data, tmp_path, monkeypatch):
    from fiptr import precision

    run = run_cfg(steps=4, val_every=2)
    run = dataclasses.replace(run, train=dataclasses.replace(run.train, amp="auto"))
    monkeypatch.setattr(precision, "cpu_flags", lambda: {"amx_bf16"})
    train(dataclasses.replace(run, train=dataclasses.replace(run.train, steps=2)), data, tmp_path / "r", progress=False)
    assert load_checkpoint(tmp_path / "r" / "checkpoint.pt").bf16 is True
    monkeypatch.setattr(precision, "cpu_flags", lambda: set())  # resumed on a machine without bf16
    seen: list[bool] = []
    real = train_module.compute_losses

    def recording_compute_losses(*a, **k):
        seen.append(a[3])  # its `amp` argument
        return real(*a, **k)

    monkeypatch.setattr(train_module, "compute_losses", recording_compute_losses)
    # the same config with 4 steps: --resume continues the 2-step run's checkpoint as a longer run would
    state = load_checkpoint(tmp_path / "r" / "checkpoint.pt").state
    state["config"]["train"]["steps"] = 4
    train_module.save_checkpoint(tmp_path / "r" / "checkpoint.pt", state)
    train(run, data, tmp_path / "r", resume=True, progress=False)
    assert seen == [True, True] and load_checkpoint(tmp_path / "r" / "checkpoint.pt").bf16 is True
    train(run, data, tmp_path / "fresh", progress=False)  # a new run on this machine decides anew
    assert load_checkpoint(tmp_path / "fresh" / "checkpoint.pt").bf16 is False


def test_tensorboard_mirrors_metrics_jsonl_with_a_prediction_picture_per_validation(data, tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "tb"
    train(run_cfg(steps=4, val_every=2), data, out, progress=False, tensorboard=True)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    events = EventAccumulator(str(out / "tensorboard"), size_guidance={"images": 0})
    events.Reload()
    loss = [(e.step, e.value) for e in events.Scalars("train/loss")]
    assert loss == [(r["step"], pytest.approx(r["loss"])) for r in rows if "grad_norm" in r]
    vpq = [(e.step, e.value) for e in events.Scalars("val/vpq_near")]
    assert vpq == [(r["step"], pytest.approx(r["vpq_near"])) for r in rows if r.get("split") == "val"]
    assert {"train/lr", "train/samples_per_s", "val/loss"} <= set(events.Tags()["scalars"])
    assert [e.step for e in events.Images("val/prediction")] == [2, 4]


def test_tensorboard_without_the_package_is_a_one_line_error(data, tmp_path, capsys, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_tensorboard(name, *args, **kwargs):
        if name.startswith("torch.utils.tensorboard"):
            raise ImportError("No module named 'tensorboard'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_tensorboard)
    with pytest.raises(SystemExit) as e:
        main(["train", "--data", str(data), "--out", str(tmp_path / "r"), "--preset", "tiny", "--tensorboard"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "pip install tensorboard" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "r").exists()
