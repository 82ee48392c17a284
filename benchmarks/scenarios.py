"""Scores by scenario: IoU and VPQ, near and far, of each method on the test samples of each scenario (highway,
exit, merge, roundabout, intersection, racetrack), as tables and grouped bars. Where does each method fail?

    python -m benchmarks.scenarios NAME=EVAL.json [NAME=EVAL.json ...] --out DIR
        # DIR/SCENARIOS.md and DIR/scenarios.png (and .svg with the plots extra), from `fiptr eval --out` files

A suite's report draws the same from its records (the mean over seeds); a record scored before the scores were
split by scenario has none, and its entry is left out.
"""

from __future__ import annotations

import argparse
import json
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from benchmarks.records import METRIC_KEYS, METRIC_TITLES, mean_std
from fiptr.charts import SERIES
from simdata.config import SCENARIOS
from simdata.show import write_png
from simdata.storage import write_text_atomic

Scores = dict[str, dict[str, dict[str, list[float]]]]  # entry -> scenario -> metric -> one value (percent) per run


def scenario_scores(records: Sequence[Mapping[str, Any]]) -> Scores:
    """Per entry, per scenario, per metric key (and "samples"): each run's value, in percent."""
    scores: Scores = {}
    for r in records:
        for scenario, m in r.get("metrics", {}).get("per_scenario", {}).items():
            cell = scores.setdefault(r["entry"], {}).setdefault(scenario, {})
            for key in METRIC_KEYS:
                cell.setdefault(key, []).append(100 * m[key])
            cell.setdefault("samples", []).append(m["samples"])
    return scores


def scenario_order(scores: Scores) -> list[str]:
    """The scenarios that any entry has: the simulator's in its order, then any other (nuScenes locations)."""
    seen = {s for by_scenario in scores.values() for s in by_scenario}
    return [s for s in SCENARIOS if s in seen] + sorted(seen - set(SCENARIOS))


def samples_of(scores: Scores) -> dict[str, int]:
    """Each scenario's test samples (the first entry's that has it: every entry is scored on the same split)."""
    return {s: next(int(c[s]["samples"][0]) for c in scores.values() if s in c) for s in scenario_order(scores)}


def scenario_tables(scores: Scores) -> list[str]:
    """Markdown: a table of VPQ and one of IoU, a row per entry, a column per scenario, cells "near / far"
    (mean ± std over runs); the header gives each scenario's test samples, and a line names the simulator's
    scenarios that no sample is of."""
    if not scores:
        return []
    order, samples = scenario_order(scores), samples_of(scores)
    lines: list[str] = []
    for metric, label in (("vpq", "VPQ"), ("iou", "IoU")):
        head = f"| {label} near / far | " + " | ".join(f"{s} ({samples[s]})" for s in order) + " |"
        lines += ["", head, "|" + "---|" * (len(order) + 1)]
        for entry, by_scenario in scores.items():
            cells = [f"{mean_std(by_scenario[s][f'{metric}_near'])} / {mean_std(by_scenario[s][f'{metric}_far'])}"
                     if s in by_scenario else "–" for s in order]  # fmt: skip
            lines.append(f"| {entry} | " + " | ".join(cells) + " |")
    absent = [s for s in SCENARIOS if s not in order]
    if absent and len(absent) < len(SCENARIOS):  # of the simulator's scenarios (not nuScenes locations only)
        lines += ["", f"No test sample is of {', '.join(absent)}: the split holds no episode of "
                  f"{'it' if len(absent) == 1 else 'them'}."]  # fmt: skip
    return lines


def means(scores: Scores) -> dict[str, dict[str, dict[str, float]]]:
    return {e: {s: {k: statistics.fmean(v) for k, v in c.items()} for s, c in by.items()} for e, by in scores.items()}


def bars_picture(scores: Scores, size: tuple[int, int] = (420, 250)) -> np.ndarray:
    """OpenCV: four panels (IoU / VPQ, near / far), a group of bars per scenario, a bar per entry, and a legend."""
    order, mean = scenario_order(scores), means(scores)
    colours = [SERIES[i % len(SERIES)] for i in range(len(scores))]
    w, h = size
    x0, x1, y0, y1 = 30, w - 6, 22, h - 24
    panels = []
    for key in METRIC_KEYS:
        img = np.full((h, w, 3), 255, np.uint8)
        cv2.putText(img, f"{METRIC_TITLES[key]} (%) by scenario", (x0, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1,
                    cv2.LINE_AA)  # fmt: skip
        for v in range(0, 101, 25):
            y = int(y1 - (y1 - y0) * v / 100)
            cv2.line(img, (x0, y), (x1, y), (230, 230, 230), 1)
            cv2.putText(img, str(v), (4, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (90, 90, 90), 1, cv2.LINE_AA)
        group = (x1 - x0) / max(len(order), 1)
        bar = 0.8 * group / max(len(scores), 1)
        for g, scenario in enumerate(order):
            left = x0 + g * group + 0.1 * group
            for k, entry in enumerate(scores):
                value = mean[entry].get(scenario, {}).get(key)
                if value is None:
                    continue
                top = int(y1 - (y1 - y0) * min(max(value, 0), 100) / 100)
                cv2.rectangle(img, (int(left + k * bar), top), (int(left + (k + 1) * bar) - 1, y1), colours[k], -1)
            cv2.putText(img, scenario[:9], (int(left), y1 + 13), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (60, 60, 60), 1,
                        cv2.LINE_AA)  # fmt: skip
        panels.append(img)
    grid = np.vstack([np.hstack(panels[:2]), np.hstack(panels[2:])])
    legend = np.full((18 * len(scores) + 8, grid.shape[1], 3), 255, np.uint8)
    for i, (colour, name) in enumerate(zip(colours, scores)):
        y = 16 + 18 * i
        cv2.rectangle(legend, (10, y - 10), (30, y), colour, -1)
        cv2.putText(legend, name, (38, y), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([grid, legend])


def write_scenario_bars(stem: Path, scores: Scores) -> Path | None:
    """stem.png (and stem.svg where matplotlib is installed) of the grouped bars; None without any scores."""
    from benchmarks import figures

    if not scores:
        return None
    if figures.have_matplotlib():
        order = scenario_order(scores)
        labels = [f"{s}\n({samples_of(scores)[s]} samples)" for s in order]
        return figures.save(figures.scenario_figure(means(scores), order, METRIC_TITLES, labels), stem)[0]
    path = stem.with_suffix(".png")
    write_png(path, bars_picture(scores))
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.scenarios", description=__doc__.splitlines()[0])
    p.add_argument("results", nargs="+", metavar="NAME=EVAL.json", help="a name and its `fiptr eval --out` file")
    p.add_argument("--out", type=Path, required=True, help="folder for SCENARIOS.md and scenarios.png")
    args = p.parse_args(argv)
    records = []
    for item in args.results:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            p.error(f"{item!r}: expected NAME=EVAL.json")
        try:
            metrics = json.loads(Path(path).read_text())
        except (OSError, ValueError) as e:
            p.error(f"{path}: cannot read a `fiptr eval --out` JSON: {e}")
        if "per_scenario" not in metrics:
            p.error(f"{path}: no per_scenario scores; score it again with `fiptr eval`, which now writes them")
        records.append({"entry": name, "metrics": metrics})
    scores = scenario_scores(records)
    args.out.mkdir(parents=True, exist_ok=True)
    picture = write_scenario_bars(args.out / "scenarios", scores)
    sources = "; ".join(f"{item.partition('=')[0]}: `{item.partition('=')[2]}`" for item in args.results)
    lines = ["# Scores by scenario", "", "Percent; the header gives each scenario's samples. From " + sources + ".",
             *scenario_tables(scores), "", f"![scores by scenario]({picture.name if picture else ''})"]  # fmt: skip
    write_text_atomic(args.out / "SCENARIOS.md", "\n".join(lines) + "\n")
    print(f"wrote {args.out / 'SCENARIOS.md'} and {picture}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
