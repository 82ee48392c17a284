"""The oracle-bev ablations (paper Tables 2, 4, 5, 6) in one table, from the four suites' records: the default
FipTR first (FADA, nothing shared, multi-frame mask matching, both branches: an entry of every ablation suite,
trained once and reused), then each ablated variant with its difference to it. It is written beside the claims
report (`benchmarks.claims.write_claims`) as PRESET-claims/ABLATIONS.md, and docs/results.md copies its table.
"""

from __future__ import annotations

import statistics
from pathlib import Path

from benchmarks.records import METRIC_KEYS, mean_std
from benchmarks.reports import table_values
from benchmarks.suites import BRANCHES, MATCHING, PREDICTOR, SHARED, Suite
from benchmarks.verdicts import ALPHA, MARKS, budget, entry_records, suite_entry, verdict

# (paper table, suite, entry, what the row changes); the first row is the default model
ROWS: tuple[tuple[str, Suite, str, str], ...] = (
    ("–", PREDICTOR, "fada", "**FipTR**"),
    ("2 predictor", PREDICTOR, "rnn", "RNN"),
    ("2 predictor", PREDICTOR, "cnn", "CNN"),
    ("2 predictor", PREDICTOR, "deformable-attention", "vanilla deformable attention"),
    ("4 shared", SHARED, "shared-mask-heads", "mask heads shared across time"),
    ("4 shared", SHARED, "shared-flow-cnn", "flow CNN shared across time"),
    ("5 matching", MATCHING, "box-only", "box-only"),
    ("5 matching", MATCHING, "single-frame-mask", "single-frame mask"),
    ("6 branches", BRANCHES, "without-box-branch", "without the box branch"),
    ("6 branches", BRANCHES, "without-mask-branch", "without the mask branch"),
)
# the default model under its name in each suite: a row's difference is against its own suite's runs of it (the
# same runs, copied, once the suites are complete; until then of the same revision and budget as the row)
DEFAULTS = {PREDICTOR.name: "fada", SHARED.name: "none-shared", MATCHING.name: "multi-frame-mask",
            BRANCHES.name: "box-and-mask-branch"}  # fmt: skip
VPQ = ("vpq_near", "vpq_far")
# the paper's detection numbers for the default model are Table 6's "box and mask branch" row
DEFAULT_PAPER = {k: v for k, v in next(e for e in BRANCHES.entries if e.name == "box-and-mask-branch").paper.items()
                 if k in ("map", "mave")}  # fmt: skip
PAPER_KEYS = {"iou_near": "IoU near", "iou_far": "IoU far", "vpq_near": "VPQ near", "vpq_far": "VPQ far",
              "map": "mAP", "mave": "mAVE"}  # fmt: skip


def _paper(paper: dict[str, float]) -> str:
    """'VPQ near / far' where the paper has both, then its detection numbers; else whatever it has."""
    pair = "vpq_near" in paper and "vpq_far" in paper
    shown = ("map", "mave") if pair else tuple(paper)
    parts = [f"{paper['vpq_near']} / {paper['vpq_far']}"] if pair else []
    parts += [f"{PAPER_KEYS[k]} {paper[k]}" for k in shown if k in paper]
    return ", ".join(parts) or "–"


def _has_box_branch(config: dict) -> bool:
    return bool(config.get("model", {}).get("loss", {}).get("box", 1))


def ablation_lines(results: Path, preset: str) -> list[str]:
    """The table's lines: per row the seeds, budget, mean ± std of IoU / VPQ near and far, mAP and mAVE, and VPQ
    near / far minus the default model's in the row's suite (DEFAULTS), marked with Welch's verdict (MARKS)."""
    head = ("| table | entry | seeds | training steps (model revision) | IoU near | IoU far | VPQ near | VPQ far | "
            "mAP | mAVE m/s | VPQ near / far minus FipTR | paper VPQ near / far (nuScenes) |")  # fmt: skip
    lines = [head, "|" + "---|" * (head.count("|") - 1)]

    for table, suite, entry, text in ROWS:
        records = entry_records(results, preset, suite, entry)
        runs = [table_values(r) for r in records]
        default = [table_values(r) for r in entry_records(results, preset, suite, DEFAULTS[suite.name])]
        paper = _paper({**DEFAULT_PAPER, **suite_entry(suite, entry).paper} if entry == ROWS[0][2] else
                       suite_entry(suite, entry).paper)  # fmt: skip
        if not runs:
            lines.append(f"| {table} | {text} | – | – |" + " – |" * 7 + f" {paper} |")
            continue
        boxes = all(_has_box_branch(r.get("config", {})) for r in records)
        detection = ("map", "mave") if boxes else ()  # without a trained box branch its mAP means nothing
        column = {k: [v[k] for v in runs if k in v and (k in METRIC_KEYS or k in detection)]
                  for k in (*METRIC_KEYS, "map", "mave")}  # fmt: skip
        cells = [mean_std(column[k]) for k in METRIC_KEYS] + [mean_std(column["map"]), mean_std(column["mave"], 2)]
        if entry == DEFAULTS[suite.name] or not default:
            delta = "–"
        else:
            delta = " / ".join(
                f"{statistics.fmean(column[k]) - statistics.fmean(d[k] for d in default):+.1f}"
                f"{MARKS[verdict(column[k], [d[k] for d in default])]}"
                for k in VPQ
            )
        lines.append(f"| {table} | {text} | {len(runs)} | {budget(records)} | {' | '.join(cells)} | {delta} | "
                     f"{paper} |")  # fmt: skip
    return lines


def ablation_report(results: Path, preset: str) -> str:
    return "\n".join([
        f"# The oracle-bev ablations on `{preset}` (paper Tables 2, 4, 5, 6)", "",
        "From the predictor, shared, matching and branches suites' records (`python -m benchmarks.claims`); test "
        "split, mean ± std over seeds, percent (mAVE in m/s). The FipTR row is the default model (the predictor "
        "suite's runs of it), an entry of every one of these suites; the differences are each row's mean minus "
        "that of the default model's runs in the row's own suite, ↑ ahead and ↓ behind at "
        f"{ALPHA:.0%} (Welch's t-test over seeds), unmarked not separable from noise, ? one seed.", "",
        *ablation_lines(results, preset),
    ]) + "\n"  # fmt: skip


def ablations_path(results: Path, preset: str) -> Path:
    return results / f"{preset}-claims" / "ABLATIONS.md"
