"""The picture of a `fiptr diagnose` result: what became of the ground truth per frame (near, far), the false
positives by area, the scores of matched and unmatched instances, VPQ against the mask threshold, and the share
of the ground truth matched by its speed at t = 0."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from fiptr.charts import FONT, SERIES, SIZE, lines, panel, stacked_bars
from fiptr.diagnose import OUTCOMES
from fiptr.diagnose_speed import SPEED_BINS

COLOURS = {  # RGB; matched green, the failures warm to cold
    "matched": (44, 160, 44), "merged": (214, 39, 40), "fragmented": (255, 127, 14),
    "poor_overlap": (188, 189, 34), "under_threshold": (31, 119, 180), "missed": (127, 127, 127),
}  # fmt: skip


def diagnosis_picture(result: dict[str, Any], title: str = "") -> np.ndarray:
    """[H, W, 3] RGB: three rows of panels and a legend ("sw" under a bar: the matches under a switched id)."""
    panels = []
    for name in ("near", "far"):
        per_t = result["outcomes"][name]
        frames = sorted(per_t, key=int)
        stacks = [[per_t[t][o] / max(per_t[t]["instances"], 1) for o in OUTCOMES] for t in frames]
        notes = [f"n={per_t[t]['instances']}\nsw={per_t[t]['switched']}" for t in frames]
        panels.append(stacked_bars(f"ground truth, {name}: share by outcome", [f"t={t}" for t in frames], stacks,
                                   [COLOURS[o] for o in OUTCOMES], 1.0, notes))  # fmt: skip
    fp = result["false_positives_by_area_m2"]["far"]
    frames = sorted(fp, key=int)
    bins = list(fp[frames[0]])
    stacks = [[float(fp[t][b]) / max(result["samples"], 1) for b in bins] for t in frames]
    top = max((sum(s) for s in stacks), default=1.0) or 1.0
    panels.append(stacked_bars("false positives per sample, far (area m2)", [f"t={t}" for t in frames], stacks,
                               list(SERIES), top, legend=bins))  # fmt: skip
    first_row = np.hstack(panels)

    centres = [(a + b) / 2 for a, b in zip(result["score_bins"], result["score_bins"][1:])]
    histograms = {f"{k} inst.": (centres, _share(v)) for k, v in result["instance_scores"]["far"].items()}
    histograms.update({f"{k} queries": (centres, _share(v)) for k, v in result.get("query_scores", {}).items()})
    second = [lines("scores (share per bin), far, t = 0..4", histograms, 1.0)]
    if "threshold_sweep" in result:
        sweep = result["threshold_sweep"]
        xs = sorted(float(k) for k in sweep)
        series = {f"VPQ {r}": (xs, [100 * sweep[f"{x:g}"][f"vpq_{r}"] for x in xs]) for r in ("near", "far")}
        second.append(lines("VPQ (%) vs mask threshold", series, 100.0,
                            {"used": result["threshold"], "best": result["preferred_threshold"]}))  # fmt: skip
    else:
        note = ["no mask threshold: its instances come", "from post-processing or a reference rule"]
        second.append(_text_panel("VPQ (%) vs mask threshold", note))
    rows = [f"samples {result['samples']}"]
    rows += [f"VPQ {r} {100 * result['scores'][f'vpq_{r}']:.1f}  IoU {100 * result['scores'][f'iou_{r}']:.1f}"
             for r in ("near", "far")]  # fmt: skip
    if "centre_error_m" in result and result["centre_error_m"].get("matched"):
        c = result["centre_error_m"]
        rows.append(f"centre error m: median {c['median']:.2f} p90 {c['p90']:.2f}")
    if "detection" in result:
        rows.append(f"box mAP {100 * result['detection']['map']:.1f}")
    second.append(_text_panel("summary", rows))
    legend = np.full((22, 3 * SIZE[0], 3), 255, np.uint8)
    x = 8
    for o in OUTCOMES:
        cv2.rectangle(legend, (x, 6), (x + 12, 16), COLOURS[o], -1)
        cv2.putText(legend, o.replace("_", " "), (x + 16, 16), FONT, 0.36, (0, 0, 0), 1, cv2.LINE_AA)
        x += 24 + 8 * len(o)
    head = np.full((22, 3 * SIZE[0], 3), 255, np.uint8)
    cv2.putText(head, title, (8, 16), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    third = [_by_speed(result, name) for name in ("near", "far")]
    followed = result.get("followed_to_last_frame", {}).get("far", {})
    rows = ["ids matched at t = 0, in the last frame", "(far): IoU > 0.5 / gone from the grid"]
    rows += [f"{b} m/s: {100 * c['iou_over_half'] / c['instances']:.1f} % / {100 * c['gone'] / c['instances']:.1f} %"
             f" of {c['instances']}" for b, c in followed.items()]  # fmt: skip
    third.append(_text_panel("followed to the last frame", rows))
    return np.vstack([head, first_row, legend, np.hstack(second), np.hstack(third)])


def _by_speed(result: dict[str, Any], name: str) -> np.ndarray:
    """The matched share per frame, a line per speed bin; every bin of either range gets a line (empty when the
    range has none), so that a bin has one colour in both panels."""
    by_range = result.get("matched_by_present_speed", {})
    per_t = by_range.get(name, {})
    frames = sorted(per_t, key=int)
    bins = [b for b in SPEED_BINS if any(b in by_t for by in by_range.values() for by_t in by.values())]
    series = {f"{b} m/s": ([float(t) for t in frames if b in per_t[t]],
                           [100 * per_t[t][b]["matched"] / per_t[t][b]["instances"] for t in frames if b in per_t[t]])
              for b in bins}  # fmt: skip
    return lines(f"matched (%), {name}, by speed at t = 0", series, 100.0, ticks=[float(t) for t in frames])


def _text_panel(title: str, rows: list[str]) -> np.ndarray:
    img = panel(title)
    for k, row in enumerate(rows):
        cv2.putText(img, row, (10, 44 + 18 * k), FONT, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def _share(counts: list[int]) -> list[float]:
    total = max(sum(counts), 1)
    return [c / total for c in counts]
