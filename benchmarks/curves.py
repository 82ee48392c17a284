"""Learning curves of training runs: the training loss (a running mean) beside the validation loss, and
validation IoU and VPQ near and far, against the step; one row of panels per run, and a table per run.

    python -m benchmarks.curves RUN [RUN ...] --out DIR   # writes DIR/curves.png and DIR/CURVES.md

A run is a `fiptr train` folder (its metrics.jsonl); its name in the pictures is the folder's name.
"""

from __future__ import annotations

import argparse
import bisect
import math
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.records import METRIC_TITLES, trained_in, training_clock
from fiptr.charts import lines
from fiptr.metrics_log import METRICS, read_metrics
from simdata.show import write_png
from simdata.storage import write_text_atomic

SMOOTH_STEPS = 250  # the training loss is a mean over this many steps back: one logged batch is noisy


def read_curve(run: Path) -> dict[str, Any]:
    """metrics.jsonl -> {"train": [step rows], "val": [validation rows], "stopped": row or None, "minutes" (of
    training in all), "val_minutes" (the training minutes at each validation)}."""
    rows = read_metrics(run)
    train = [r for r in rows if "grad_norm" in r]
    clock = [s / 60 for s in training_clock(train)]
    steps = [r["step"] for r in train]
    val = [r for r in rows if r.get("split") == "val"]
    val_minutes = [clock[i - 1] if (i := bisect.bisect_right(steps, r["step"])) else 0.0 for r in val]
    stopped = next((r for r in rows if "stopped" in r), None)
    return {"train": train, "val": val, "stopped": stopped, "minutes": (clock or [0.0])[-1], "val_minutes": val_minutes}


def suite_curves(out: Path, records: Sequence[Mapping[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Per trained entry of a suite folder `out`, the learning curve of each of its runs with a metrics.jsonl (a
    copied record's: its source's)."""
    curves: dict[str, list[dict[str, Any]]] = {}
    for r in records:
        if r.get("seed") is None:
            continue
        run = trained_in(out, r)
        if (run / METRICS).is_file():
            curves.setdefault(r["entry"], []).append(read_curve(run))
    return curves


def against_minutes(curves: dict[str, list[dict[str, Any]]], key: str) -> dict[str, tuple[list[float], list[float]]]:
    """Per entry: (training minutes, validation `key` in percent) at each validation step that all its runs
    reached, both the mean over the runs. A run's validations on another number of samples than its first (the
    last, on the whole split) are left out: a curve compares like with like."""
    out = {}
    for entry, runs in curves.items():
        kept = [[(r, m) for r, m in zip(c["val"], c["val_minutes"]) if r.get("samples") == c["val"][0].get("samples")]
                for c in runs if c["val"]]  # fmt: skip
        steps = sorted(set.intersection(*({r["step"] for r, _ in k} for k in kept))) if kept else []
        if not steps:
            continue
        at = [{r["step"]: (m, r[key]) for r, m in k} for k in kept]
        out[entry] = ([statistics.fmean(a[s][0] for a in at) for s in steps],
                      [100 * statistics.fmean(a[s][1] for a in at) for s in steps])  # fmt: skip
    return out


def write_minutes_plot(stem: Path, curves: dict[str, list[dict[str, Any]]]) -> Path | None:
    """stem.png (and stem.svg with matplotlib): validation VPQ near and far against training minutes, a line per
    entry (the mean over its runs); None without any curve."""
    from benchmarks import figures

    series = {key: against_minutes(curves, key) for key in ("vpq_near", "vpq_far")}
    if not series["vpq_near"]:
        return None
    if figures.have_matplotlib():
        return figures.save(figures.minutes_figure(series, METRIC_TITLES), stem)[0]
    panels = [lines(f"validation {METRIC_TITLES[key]} (%) vs training minutes", s, 100.0,
                    ticks=minute_ticks(s)) for key, s in series.items()]  # fmt: skip
    write_png(stem.with_suffix(".png"), np.hstack(panels))
    return stem.with_suffix(".png")


def minute_ticks(series: dict[str, tuple[list[float], list[float]]]) -> list[float]:
    top = max(max(xs) for xs, _ in series.values())
    step = next(s for s in (5, 10, 15, 30, 60, 120, 240, 480, 960) if top / s <= 6)
    return [float(t) for t in range(0, int(top) + 1, step)]


def smoothed_loss(train: list[dict[str, Any]], at: list[int]) -> list[float]:
    """The mean training loss of the logged steps in (s - SMOOTH_STEPS, s], for each step s of `at`."""
    steps = np.array([r["step"] for r in train])
    loss = np.array([r["loss"] for r in train])
    out = []
    for s in at:
        window = loss[(steps > s - SMOOTH_STEPS) & (steps <= s)]
        out.append(float(window.mean()) if len(window) else math.nan)
    return out


def curves_picture(curves: dict[str, dict[str, Any]]) -> np.ndarray:
    rows = []
    for name, c in curves.items():
        val_steps = [r["step"] for r in c["val"]]
        train_steps = [r["step"] for r in c["train"]][:: max(len(c["train"]) // 100, 1)]
        train_loss = smoothed_loss(c["train"], train_steps)
        val_loss = [r.get("loss", math.nan) for r in c["val"]]
        every = [v for v in train_loss + val_loss if math.isfinite(v)] or [0.0, 1.0]
        lo, hi = min(every), max(every)
        ticks = val_steps[:: max(len(val_steps) // 6, 1)] or [0]
        panels = [lines(f"{name}: loss (train: mean of {SMOOTH_STEPS} steps)",
                        {"train": (train_steps, train_loss), "val": (val_steps, val_loss)}, hi, ticks=ticks,
                        bottom=min(lo, 0.0))]  # fmt: skip
        marks = {"best": c["stopped"]["best"]["step"]} if c["stopped"] else None
        for metric in ("vpq", "iou"):
            series = {f"{metric.upper()} {r}": (val_steps, [100 * v[f"{metric}_{r}"] for v in c["val"]])
                      for r in ("near", "far")}  # fmt: skip
            panels.append(lines(f"{name}: validation {metric.upper()} (%)", series, 100.0, marks, ticks))
        rows.append(np.hstack(panels))
    return np.vstack(rows)


def write_curves(curves: dict[str, dict[str, Any]], stem: Path) -> list[Path]:
    """stem.png, and stem.svg where matplotlib is installed (benchmarks.figures); the files written."""
    from benchmarks import figures

    if figures.have_matplotlib():
        smoothed = {}
        for name, c in curves.items():
            steps = [r["step"] for r in c["train"]][:: max(len(c["train"]) // 200, 1)]
            smoothed[name] = (steps, smoothed_loss(c["train"], steps))
        return figures.save(figures.learning_figure(curves, smoothed, SMOOTH_STEPS), stem)
    write_png(stem.with_suffix(".png"), curves_picture(curves))
    return [stem.with_suffix(".png")]


def curves_table(curves: dict[str, dict[str, Any]]) -> str:
    out = []
    for name, c in curves.items():
        val_steps = [r["step"] for r in c["val"]]
        train_loss = smoothed_loss(c["train"], val_steps)
        status = (f"stopped at step {c['stopped']['step']}: no gain for the last evaluations since step "
                  f"{c['stopped']['best']['step']}" if c["stopped"] else "not stopped")  # fmt: skip
        out += [f"### {name}", "", f"{status}; {c['minutes']:.0f} min of training on the recorded machine.", "",
                "| step | train loss | val loss | IoU near | IoU far | VPQ near | VPQ far |",
                "|---|---|---|---|---|---|---|"]  # fmt: skip
        for r, tl in zip(c["val"], train_loss):
            vl = r.get("loss", math.nan)
            out.append(f"| {r['step']} | {tl:.3f} | {vl:.3f} | " + " | ".join(
                f"{100 * r[k]:.1f}" for k in ("iou_near", "iou_far", "vpq_near", "vpq_far")) + " |")  # fmt: skip
        if c["val"]:
            best = max(c["val"], key=lambda r: statistics.fmean([r["vpq_near"], r["vpq_far"]]))
            out += ["", f"Best validation VPQ (mean of near and far) at step {best['step']}.", ""]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+", help="fiptr train folders (with metrics.jsonl)")
    p.add_argument("--out", type=Path, required=True, help="folder for curves.png and CURVES.md")
    args = p.parse_args(argv)
    missing = [str(r) for r in args.runs if not (r / METRICS).is_file()]
    if missing:
        p.error(f"no metrics.jsonl in {', '.join(missing)}")
    curves = {run.name: read_curve(run) for run in args.runs}
    args.out.mkdir(parents=True, exist_ok=True)
    pictures = write_curves(curves, args.out / "curves")
    write_text_atomic(args.out / "CURVES.md", "# Learning curves\n\n" + curves_table(curves))
    print(f"wrote {', '.join(map(str, pictures))} and {args.out / 'CURVES.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
