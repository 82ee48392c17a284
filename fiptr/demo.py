"""`fiptr demo`, the README's main job: generate the tiny dataset, score the reference predictors, draw."""

from __future__ import annotations

import json
from pathlib import Path

from simdata.config import PRESETS, to_dict
from simdata.storage import MANIFEST


def run_demo(out: Path, *, workers: int = 2) -> int:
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
        print(f"[1/3] reusing the tiny dataset in {data}")
    else:
        print(f"[1/3] generating the tiny dataset in {data}")
        generate_dataset(cfg, data, workers=workers, preset="tiny")
    print("[2/3] scoring the reference predictors on the test split")
    ds = SimBEVDataset(data, "test", cameras=False)
    for name in PREDICTORS:
        predict = build_predictor(name, grid=ds.grid, dt_s=cfg.sim.keyframe_s)
        result = {**evaluate(ds, predict, ds.grid, progress=False), "predictor": name, "split": "test"}
        write_json_atomic(out / f"eval_{name}.json", result)
        print(format_scores(name, result))
    picture = show_sample(data, 0, out / "sample.png", split="test")
    print(f"[3/3] wrote {picture}: cameras, BEV instances (future faded) and backward flow")
    return 0
