"""The run layer is family-agnostic: a third model family, defined here and nowhere else, trains, checkpoints,
resumes and evaluates through fiptr.train and fiptr.evaluate unchanged."""

import dataclasses
import json
from pathlib import Path
from typing import cast

import pytest
import torch
import torch.nn.functional as F
from torch import nn

import fiptr.train as train_module
from fiptr.checkpoint import load_checkpoint
from fiptr.config import RUN_PRESETS, ModelKind
from fiptr.evaluate import evaluate_model
from fiptr.model.family import Criterion, InstancePredictionModel, ModelFamily
from fiptr.train import train
from simdata.config import DATA_PRESETS
from simdata.dataset import SimBEVDataset
from tests.helpers import straight_dataset


class Persistence(InstancePredictionModel):
    """Every future frame is the present one: one learned gain on the present occupancy's logit."""

    def __init__(self, frames: int) -> None:
        super().__init__()
        self.frames = frames
        self.gain = nn.Parameter(torch.zeros(()))

    def forward(self, batch):
        present = batch["past_instance"][:, -1]  # (B, H, W) ids
        logits = self.gain * (2 * (present > 0).float() - 1)
        return {"logits": logits[:, None].expand(-1, self.frames, -1, -1), "ids": present}

    def instances(self, out, threshold=0.3):
        keep = out["logits"].sigmoid() > threshold
        return torch.where(keep, out["ids"][:, None].long(), torch.zeros_like(keep, dtype=torch.long))

    def foreground_probability(self, out):
        return out["logits"].sigmoid()


class OccupancyBCE(Criterion):
    def forward(self, outputs, batch, count_mean=None):
        bce = F.binary_cross_entropy_with_logits(outputs["logits"], (batch["instance"] > 0).float())
        return 2 * bce, {"loss_bce": bce}


PERSISTENCE = ModelFamily(
    "persistence",
    build_model=lambda cfg, data: Persistence(data.labels.future_frames + 1),
    build_criterion=lambda cfg, grid: OccupancyBCE(),
)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return straight_dataset(tmp_path_factory.mktemp("family") / "ds", ["train", "train", "val"], DATA_PRESETS["tiny"])


def test_a_third_family_trains_resumes_and_evaluates_through_the_run_layer(data, tmp_path, monkeypatch):
    run = RUN_PRESETS["tiny"]
    model_cfg = dataclasses.replace(run.model, encoder=dataclasses.replace(run.model.encoder, input="oracle-bev"))
    run = dataclasses.replace(run, model=model_cfg, train=dataclasses.replace(run.train, steps=20, val_every=10,
                              log_every=1, lr=0.05, warmup_steps=1, channels_last=False))  # fmt: skip
    out = tmp_path / "run"
    real, calls = train_module.compute_losses, []

    def killed_at_step_13(*args, **kwargs):
        calls.append(1)
        if len(calls) == 13:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(train_module, "compute_losses", killed_at_step_13)
    with pytest.raises(KeyboardInterrupt):
        train(run, data, out, progress=False, family=PERSISTENCE)
    monkeypatch.undo()
    result = train(run, data, out, resume=True, progress=False, family=PERSISTENCE)  # from the step-10 checkpoint
    records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in records if "split" not in r]
    assert [r["step"] for r in records if "split" not in r] == list(range(1, 21))  # resumed, each step once
    assert losses[-1] < losses[0] - 0.1 and all(r["loss"] == 2 * r["loss_bce"] for r in records if "split" not in r)
    assert result["vpq_near"] > 0.5  # the present frame of a persistence model is right

    ckpt = load_checkpoint(out / "checkpoint.pt")
    model = cast(Persistence, ckpt.model(family=PERSISTENCE))
    assert model.gain.item() == pytest.approx(ckpt.weights["gain"].item()) and model.gain.item() > 0.5
    scores = evaluate_model(model, SimBEVDataset(data, "val", cameras=False), progress=False)
    assert scores["vpq_near"] == pytest.approx(result["vpq_near"])


def test_the_run_layer_names_no_family():
    root = Path(__file__).parents[2]
    for name in ("fiptr/train.py", "fiptr/evaluate.py", "fiptr/cli.py", "fiptr/diagnose.py", "benchmarks/runner.py",
                 "benchmarks/model_speed.py"):  # fmt: skip
        text = (root / name).read_text()
        assert 'kind == "dense"' not in text and "baselines.dense" not in text and "SetCriterion" not in text, name


def test_each_family_names_its_instance_head():
    from fiptr.models import build_model

    families: tuple[tuple[ModelKind, str], ...] = (("fiptr", "decoder"), ("dense", "heads"))
    for kind, head in families:
        run = RUN_PRESETS["tiny"]
        model = build_model(dataclasses.replace(run.model, kind=kind), DATA_PRESETS["tiny"])
        assert model.instance_head is getattr(model, head)
        assert not any(k.startswith("instance_head") for k in model.state_dict())  # checkpoints keep their keys
