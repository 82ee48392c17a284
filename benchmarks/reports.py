"""A suite's reports, rebuilt from its records after every finished run: DIR/results.json (the records and a
summary per entry) and DIR/RESULTS.md (the table, the horizon plot, the qualitative pictures)."""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any

from benchmarks.records import METRIC_KEYS, RunRecord, trained_in, training_seconds
from benchmarks.suites import Suite
from fiptr.metrics_log import METRICS
from simdata.storage import write_json_atomic, write_text_atomic


def table_values(record: RunRecord) -> dict[str, float]:
    """A record's table values: IoU / VPQ in percent, and with a box branch mAP (percent) and mAVE (m/s)."""
    m = record["metrics"]
    out = {k: 100 * m[k] for k in METRIC_KEYS}
    if "detection" in m:
        out["map"], out["mave"] = 100 * m["detection"]["map"], m["detection"]["mave"]
    return out


def summarise(records: list[RunRecord]) -> list[dict[str, Any]]:
    """Per entry (in suite order): mean and sample standard deviation over seeds of each value."""
    rows: dict[str, dict[str, Any]] = {}
    for r in records:
        row = rows.setdefault(r["entry"], {"entry": r["entry"], "track": r["track"], "paper": r.get("paper") or {},
                                           "values": {}, "minutes": []})  # fmt: skip
        for k, v in table_values(r).items():
            row["values"].setdefault(k, []).append(v)
        if "train_seconds" in r:
            row["minutes"].append(r["train_seconds"] / 60)
    out = []
    for row in rows.values():
        v = row.pop("values")
        row["runs"] = len(v["iou_near"])
        row["mean"] = {k: statistics.fmean(x) for k, x in v.items()}
        row["std"] = {k: statistics.stdev(x) if len(x) > 1 else 0.0 for k, x in v.items()}
        out.append(row)
    return out


def _cell(row: dict[str, Any], key: str, digits: int = 1) -> str:
    if key not in row["mean"]:
        return "–"
    m, s = row["mean"][key], row["std"][key]
    return f"{m:.{digits}f} ± {s:.{digits}f}" if row["runs"] > 1 else f"{m:.{digits}f}"


def _paper(p: dict[str, float], *keys: str) -> str:
    return " / ".join(str(p[k]) if k in p else "–" for k in keys) if p else "–"


def with_training_seconds(out: Path, record: RunRecord) -> RunRecord:
    """`record` with train_seconds read again from its run's metrics.jsonl where that is there, so that a fix to
    the training clock (benchmarks.records.training_clock) reaches runs recorded before it."""
    run = trained_in(out, record) if record.get("seed") is not None else None
    seconds = training_seconds(run) if run is not None and (run / METRICS).is_file() else 0.0
    return {**record, "train_seconds": seconds} if seconds > 0 else record


def write_reports(out: Path, suite: Suite, records: list[RunRecord]) -> None:
    from benchmarks.curves import suite_curves, write_minutes_plot
    from benchmarks.plots import write_horizon_plot
    from benchmarks.scenarios import scenario_scores, scenario_tables, write_scenario_bars

    records = [with_training_seconds(out, r) for r in records]
    summary = summarise(records)
    write_json_atomic(out / "results.json", {"suite": suite.name, "title": suite.title, "summary": summary,
                                             "records": records})  # fmt: skip
    det = suite.detection
    head = "| entry | track | runs | IoU near | IoU far | VPQ near | VPQ far |" + (" mAP | mAVE m/s |" if det else "")
    head += " train min | paper IoU n / f | paper VPQ n / f |" + (" paper mAP / mAVE |" if det else "")
    preset = f" --preset {records[0]['preset']}" if records and "preset" in records[0] else ""
    lines = [f"# {suite.title}", "", f"`fiptr-bench --suite {suite.name}{preset}`; test split; mean ± std over seeds, "
             "percent. The paper's columns are its nuScenes numbers, for orientation only.", "", head,
             "|" + "---|" * (head.count("|") - 1)]  # fmt: skip
    for row in summary:
        cells = [_cell(row, k) for k in METRIC_KEYS] + ([_cell(row, "map"), _cell(row, "mave", 2)] if det else [])
        minutes = f"{statistics.fmean(row['minutes']):.1f}" if row["minutes"] else "–"
        p = row["paper"]
        papers = [_paper(p, "iou_near", "iou_far"), _paper(p, "vpq_near", "vpq_far")]
        papers += [_paper(p, "map", "mave")] if det else []
        lines.append(f"| {row['entry']} | {row['track']} | {row['runs']} | {' | '.join(cells)} | {minutes} | "
                     f"{' | '.join(papers)} |")  # fmt: skip
    copies = sorted({(r["entry"], r.get("seed", 0), r["reused_from"]) for r in records if "reused_from" in r})
    if copies:
        lines += ["", "Not retrained, the same config as another suite's run: " +
                  "; ".join(f"{e} seed {k} is `{src}`" for e, k, src in copies) + "."]  # fmt: skip
    if write_horizon_plot(out, records):
        lines += ["", "![IoU and VPQ against the horizon](horizon.png)"]
    if write_minutes_plot(out / "learning", suite_curves(out, records)):
        lines += ["", "![validation VPQ against training minutes, the mean over seeds](learning.png)"]
    qualitative = [f"![FipTR and the dense baseline, {t}](qualitative_{t}.png)" for t in ("oracle-bev", "cameras")
                   if (out / f"qualitative_{t}.png").exists()]  # fmt: skip
    lines += [""] + qualitative if qualitative else []
    by_scenario = scenario_scores(records)
    if by_scenario:
        lines += ["", "## By scenario", "", "The same test samples split by the scenario of their episode; "
                  "mean ± std over seeds, percent; the header gives each scenario's test samples.",
                  *scenario_tables(by_scenario)]  # fmt: skip
        if write_scenario_bars(out / "scenarios", by_scenario):
            lines += ["", "![IoU and VPQ by scenario](scenarios.png)"]
    if records:
        lines += ["", f"Machine: {records[-1].get('machine', '?')}."]
    write_text_atomic(out / "RESULTS.md", "\n".join(lines) + "\n")


def write_speed_report(out: Path, records: list[dict[str, Any]]) -> None:
    from benchmarks.model_speed import reference_note, table_header, table_row

    write_json_atomic(out / "results.json", {"suite": "speed", "records": records})
    models = [r for r in records if r["kind"] == "model"]
    gens = [r for r in records if r["kind"] == "generator"]
    lines = ["# Speed and memory", "", "`fiptr-bench --suite speed`: one sample per forward pass for the latencies, "
             "the preset's batch for training; the presets' precision (`train.amp=auto`: bf16 autocast where the "
             "hardware multiplies bf16 natively, else fp32; the amp column says which ran); each model row in its "
             "own process.", "",
             *table_header(), *[table_row(r["entry"], r) for r in models], "",
             "| generator scenario | simulate ms/frame | render ms/frame | write ms/frame | labels ms/sample | "
             "frames/s/core |", "|---|---|---|---|---|---|",
             *[f"| {r['scenario']} | {r['sim_ms']:.1f} | {r['render_ms']:.1f} | {r['write_ms']:.1f} | "
               f"{r['labels_ms']:.1f} | {r['fps']:.0f} |" for r in gens]]  # fmt: skip
    notes = sorted({reference_note(r) for r in models if "matmul_n" in r})
    if notes:
        lines += ["", "Achieved FLOP/s are a fraction of the " + "; ".join(notes) + "."]
    if records:
        lines += ["", f"Machine: {records[-1].get('machine', '?')}."]
    write_text_atomic(out / "RESULTS.md", "\n".join(lines) + "\n")
