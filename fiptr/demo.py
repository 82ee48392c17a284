"""`fiptr demo`, the README's main job: generate the tiny dataset, score the reference predictors, train FipTR
for about a minute on the camera track, score it, draw."""

from __future__ import annotations

import json
from pathlib import Path

from simdata.config import PRESETS, to_dict
from simdata.storage import MANIFEST

DEMO_STEPS = 150  # about a minute on two cores: enough to see the loss fall, not to learn the task


def run_demo(out: Path, *, workers: int = 2, steps: int = DEMO_STEPS) -> int:
    from fiptr.baselines.reference import PREDICTORS, build_predictor
    from fiptr.cli import format_scores
    from fiptr.evaluate import evaluate
    from simdata.dataset import SimBEVDataset
    from simdata.generate import generate_dataset
    from simdata.show import show_sample
    from simdata.storage import write_json_atomic

    out = Path(out)
    data = out / "data"
    cfg = PRESETS["tiny"]
    manifest = data / MANIFEST
    if manifest.exists() and json.loads(manifest.read_text()).get("config") == to_dict(cfg):
        print(f"[1/4] reusing the tiny dataset in {data}")
    else:
        print(f"[1/4] generating the tiny dataset in {data}")
        generate_dataset(cfg, data, workers=workers, preset="tiny")
    print("[2/4] scoring the reference predictors on the test split")
    ds = SimBEVDataset(data, "test", cameras=False)
    for name in PREDICTORS:
        predict = build_predictor(name, grid=ds.grid, dt_s=cfg.sim.keyframe_s)
        result = {**evaluate(ds, predict, ds.grid, progress=False), "predictor": name, "split": "test"}
        write_json_atomic(out / f"eval_{name}.json", result)
        print(format_scores(name, result))
    picture = show_sample(data, 0, out / "sample.png", split="test")
    print(f"      wrote {picture}: cameras, BEV instances (future faded) and backward flow")

    import dataclasses

    from fiptr.cli import main as cli_main
    from fiptr.config import PRESETS as RUN_PRESETS
    from fiptr.train import train

    run_dir = out / "fiptr"
    print(f"[3/4] training FipTR (tiny preset, camera track) for {steps} steps into {run_dir}")
    run = RUN_PRESETS["tiny"]
    run = dataclasses.replace(run, train=dataclasses.replace(run.train, steps=steps, val_every=steps))
    train(run, data, run_dir, resume=(run_dir / "checkpoint.pt").exists())
    print("[4/4] scoring it on the test split")
    return cli_main(["eval", "--data", str(data), "--checkpoint", str(run_dir / "checkpoint.pt"),
                     "--out", str(out / "eval_fiptr.json"), "--pictures", "2", "--quiet"])  # fmt: skip
