"""`fiptr demo`, the README's main job: generate the tiny dataset, score the reference predictors, train FipTR
for about a minute on the perfect-perception track, score it, draw, and say what the numbers mean."""

from __future__ import annotations

import json
from pathlib import Path

from simdata.config import DATA_PRESETS, to_dict
from simdata.storage import MANIFEST

DEMO_STEPS = 400  # about a minute on two cores
# The tiny preset with its predictor and decoder on 2-cell blocks and a higher learning rate: in 400 steps FipTR
# finds most present vehicles (test VPQ near ~6, IoU near ~10 on this project's CPU), where the camera track's
# 150 steps of the first demo scored 0 (no query score cleared the mask threshold).
DEMO_SETS = ("train.lr=1e-3", "model.bev_stride=2")
EXPLANATION = """\
What the numbers mean (IoU: vehicle cells; VPQ: instances tracked with their ids, t = 0..4; near 30 m, far 100 m):
  static and constant-velocity read the true present boxes (constant-velocity also their true velocities), so
  they score 100 at t = 0; occupancy-velocity and FipTR read only the true past occupancy (the oracle-bev track):
  the first moves each car along the velocity its past footprints show, the second learns, here for a minute on
  {train} samples. Trained longer on the small preset it reaches the scores of the README's tables."""


def run_demo(out: Path, *, workers: int = 2, steps: int = DEMO_STEPS) -> int:
    from fiptr.baselines.reference import REFERENCE_PREDICTORS, build_reference_predictor
    from fiptr.checkpoint import load_checkpoint
    from fiptr.evaluate import evaluate, evaluate_checkpoint, format_scores
    from simdata.dataset import SimBEVDataset
    from simdata.generate import generate_dataset
    from simdata.show import show_sample
    from simdata.storage import write_json_atomic

    out = Path(out)
    data = out / "data"
    cfg = DATA_PRESETS["tiny"]
    manifest = data / MANIFEST
    if manifest.exists() and json.loads(manifest.read_text()).get("config") == to_dict(cfg):
        print(f"[1/4] reusing the tiny dataset in {data}")
    else:
        print(f"[1/4] generating the tiny dataset in {data}")
        generate_dataset(cfg, data, workers=workers, preset="tiny")
    print("[2/4] scoring the reference predictors on the test split")
    ds = SimBEVDataset(data, "test", cameras=False)
    for name in REFERENCE_PREDICTORS:
        predict = build_reference_predictor(name, grid=ds.grid, dt_s=cfg.sim.keyframe_s)
        result = {**evaluate(ds, predict, ds.grid, progress=False), "predictor": name, "split": "test"}
        write_json_atomic(out / f"eval_{name}.json", result)
        print(format_scores(name, result))
    picture = show_sample(data, 0, out / "sample.png", split="test")
    print(f"      wrote {picture}: cameras, BEV instances (future faded) and backward flow")

    from fiptr.config import resolve_run_config
    from fiptr.train import train

    run_dir = out / "fiptr"
    print(f"[3/4] training FipTR (tiny preset, oracle-bev track) for {steps} steps into {run_dir}")
    sets = [*DEMO_SETS, f"train.steps={steps}", f"train.val_every={steps}"]
    run = resolve_run_config("tiny", input="oracle-bev", sets=sets)
    train(run, data, run_dir, resume=(run_dir / "checkpoint.pt").exists())
    print("[4/4] scoring it on the test split")
    result = evaluate_checkpoint(load_checkpoint(run_dir / "checkpoint.pt"), ds, out / "eval_fiptr.json", pictures=2,
                                 progress=False)  # fmt: skip
    print(format_scores("fiptr", result))
    print(EXPLANATION.format(train=len(SimBEVDataset(data, "train", cameras=False))))
    return 0
