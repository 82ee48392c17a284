"""A suite's pictures: IoU and VPQ against the prediction horizon (DIR/horizon.png, from the records) and by
scenario (DIR/scenarios.png, where the records have scores by scenario), and
FipTR against the dense baseline and the ground truth on the same test samples (DIR/qualitative_TRACK.png,
from the seed-0 checkpoints, where both were trained here); or a run's learning curves.

    python -m benchmarks.plots DIR --data data/small [--samples 3]
    python -m benchmarks.plots RUN        # a fiptr train folder: RUN/curves.png (and .svg)

The charts are drawn with matplotlib, PNG and SVG, where the `plots` extra is installed (benchmarks.figures),
else with OpenCV, which the project has anyway.
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from benchmarks.records import METRIC_TITLES, RECORD, load_record, trained_in
from fiptr.metrics_log import METRICS
from simdata.show import write_png

# matplotlib's tab10 (RGB): distinct on white, where golden-angle hues put the 6th line beside the 1st
PALETTE = np.array([(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75),
                    (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)], np.uint8)  # fmt: skip
PANELS = tuple(METRIC_TITLES.items())


def horizon_curves(records: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, list[float]]]:
    """Per entry, per metric key: the mean over its runs of the per-frame value at t = 0..T-1, in percent."""
    by_entry: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        if "per_frame" in r.get("metrics", {}):
            by_entry.setdefault(r["entry"], []).append(r["metrics"]["per_frame"])
    curves: dict[str, dict[str, list[float]]] = {}
    for entry, runs in by_entry.items():
        frames = sorted(runs[0], key=int)
        curves[entry] = {k: [100 * statistics.fmean(run[t][k] for run in runs) for t in frames] for k, _ in PANELS}
    return curves


def horizon_plot(curves: dict[str, dict[str, list[float]]], dt_s: float = 0.5, size: int = 260) -> np.ndarray:
    """Four panels (IoU / VPQ, near / far) of value against time ahead, one line per entry, and a legend."""
    colours = PALETTE[np.arange(len(curves)) % len(PALETTE)]
    pad_l, pad_b, pad_t = 34, 26, 22
    panels = []
    for key, title in PANELS:
        img = np.full((size, size, 3), 255, np.uint8)
        x0, x1, y0, y1 = pad_l, size - 8, pad_t, size - pad_b
        cv2.rectangle(img, (x0, y0), (x1, y1), (200, 200, 200), 1)
        for v in range(0, 101, 25):  # percent gridlines
            y = int(y1 - (y1 - y0) * v / 100)
            cv2.line(img, (x0, y), (x1, y), (230, 230, 230), 1)
            cv2.putText(img, str(v), (4, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (90, 90, 90), 1, cv2.LINE_AA)
        n = max((len(c[key]) for c in curves.values()), default=1)
        for t in range(n):
            x = int(x0 + (x1 - x0) * t / max(n - 1, 1))
            cv2.putText(img, f"{t * dt_s:g}", (x - 6, y1 + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (90, 90, 90), 1)
        for colour, c in zip(colours, curves.values()):
            pts = [(int(x0 + (x1 - x0) * t / max(n - 1, 1)), int(y1 - (y1 - y0) * min(max(v, 0), 100) / 100))
                   for t, v in enumerate(c[key])]  # fmt: skip
            cv2.polylines(img, [np.array(pts, np.int32)], False, tuple(int(x) for x in colour), 2, cv2.LINE_AA)
            for p in pts:
                cv2.circle(img, p, 3, tuple(int(x) for x in colour), -1, cv2.LINE_AA)
        cv2.putText(img, f"{title} (%) vs seconds ahead", (x0, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)  # fmt: skip
        panels.append(img)
    legend = np.full((18 * len(curves) + 8, 4 * size, 3), 255, np.uint8)
    for i, (colour, name) in enumerate(zip(colours, curves)):
        y = 16 + 18 * i
        cv2.line(legend, (10, y - 4), (34, y - 4), tuple(int(x) for x in colour), 3)
        cv2.putText(legend, name, (42, y), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([np.hstack(panels), legend])


def write_horizon_plot(out: Path, records: Sequence[Mapping[str, Any]]) -> Path | None:
    """out/horizon.png, and out/horizon.svg where matplotlib is installed (benchmarks.figures); None if no
    record has per-frame metrics."""
    from benchmarks import figures

    curves = horizon_curves(records)
    if not curves:
        return None
    if figures.have_matplotlib():
        return figures.save(figures.horizon_figure(curves, PANELS), out / "horizon")[0]
    write_png(out / "horizon.png", horizon_plot(curves))
    return out / "horizon.png"


def seed0_checkpoint(out: Path, entry: str) -> Path:
    """The checkpoint of `entry`'s seed-0 run in the suite folder `out`, or of the run it was copied from."""
    run = out / "runs" / entry / "seed0"
    if not (run / "checkpoint.pt").exists() and (run / RECORD).exists():
        run = trained_in(out, load_record(run / RECORD))
    return run / "checkpoint.pt"


def write_qualitative(out: Path, data: Path, samples: int = 3, device: str = "cpu") -> list[Path]:
    """For each track with seed-0 checkpoints of both fiptr-TRACK and dense-TRACK under out/runs: their
    predictions and the ground truth on `samples` evenly spaced test samples, stacked."""
    import torch

    from fiptr.checkpoint import load_checkpoint
    from fiptr.pictures import comparison_strip
    from simdata.dataset import SimBEVDataset, collate, to_device

    written = []
    for track in ("oracle-bev", "cameras"):
        paths = {name: seed0_checkpoint(out, f"{name}-{track}") for name in ("fiptr", "dense")}
        if not all(p.exists() for p in paths.values()):
            continue
        ckpts = {name: load_checkpoint(p, device) for name, p in paths.items()}
        models = {name: (c.model(device), c.run) for name, c in ckpts.items()}
        ds = SimBEVDataset(data, "test", cameras=track == "cameras")
        strips = []
        for k in range(samples):
            i = k * len(ds) // samples
            batch = to_device(collate([ds[i]]), torch.device(device))
            preds = {}
            with torch.no_grad():
                for name, (model, run) in models.items():
                    preds[name] = model.instances(model(batch), run.model.mask_threshold)[0].cpu().numpy()
            gt, drivable = batch["instance"][0].cpu().numpy(), batch["drivable"][0].cpu().numpy()
            strips.append(comparison_strip(gt, preds, drivable, 160))
        gap = np.full((10, strips[0].shape[1], 3), 255, np.uint8)
        path = out / f"qualitative_{track}.png"
        write_png(path, np.vstack([x for s in strips for x in (s, gap)][:-1]))
        written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    import json

    from benchmarks.curves import read_curve, write_curves

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dir", type=Path, help="a suite's --out folder, or a fiptr train folder (learning curves)")
    parser.add_argument("--data", type=Path, help="the dataset, for the qualitative pictures")
    parser.add_argument("--samples", type=int, default=3)
    args = parser.parse_args(argv)
    if (args.dir / METRICS).is_file():
        for picture in write_curves({args.dir.resolve().name: read_curve(args.dir)}, args.dir / "curves"):
            print(f"wrote {picture}")
        return 0
    if not (args.dir / "results.json").is_file():
        parser.error(f"{args.dir}: neither a suite folder (results.json) nor a run folder (metrics.jsonl)")
    from benchmarks.scenarios import scenario_scores, write_scenario_bars

    records = json.loads((args.dir / "results.json").read_text())["records"]
    bars = write_scenario_bars(args.dir / "scenarios", scenario_scores(records))
    for path in [write_horizon_plot(args.dir, records), bars] + (write_qualitative(args.dir, args.data, args.samples)
                                                          if args.data else []):  # fmt: skip
        if path:
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
