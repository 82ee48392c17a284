"""A suite's record files: DIR/runs/ENTRY/seedK/record.json for a trained entry, DIR/runs/ENTRY/record.json for a
reference predictor; reading them back in suite order, and what a run's training curve says about its time."""

from __future__ import annotations

import json
import os
import platform
import statistics
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypedDict

from benchmarks.suites import Entry, Suite
from fiptr.metrics_log import read_metrics

RECORD = "record.json"
METRIC_KEYS = ("iou_near", "iou_far", "vpq_near", "vpq_far")
METRIC_TITLES = {"iou_near": "IoU near", "iou_far": "IoU far", "vpq_near": "VPQ near", "vpq_far": "VPQ far"}


class RunRecord(TypedDict, total=False):
    """One finished run (or reference predictor) of a suite, as record.json holds it.

    model: the trained model family (RunConfig.model.kind); reference: the reference predictor's name; a record
    has one or the other. config, model_revision, data_digest and device identify what a trained run trained
    (`benchmarks.runner.find_identical_run`); reused_from names the record this one copies (a path relative to
    the suites' parent folder). metrics: `fiptr eval`'s JSON, less its "predictor", "data" and "split".
    """

    suite: str
    preset: str
    machine: str
    entry: str
    model: str
    reference: str
    track: str
    seed: int | None
    overrides: list[str]
    command: str
    config: dict[str, Any]
    model_revision: int
    data_digest: str
    device: str
    resumed: bool
    train_seconds: float
    samples_per_s: float | None
    peak_rss_mib: float
    metrics: dict[str, Any]
    paper: dict[str, float]
    reused_from: str


def require_runs(out: Path, flag: str = "--report") -> None:
    """`--report` and `--status` read a suite folder's runs: refuse a folder that has none (a typo)."""
    if not (Path(out) / "runs").is_dir():
        raise ValueError(f"{flag}: {out} holds no suite runs (no {Path(out) / 'runs'})")


def run_dir(out: Path, entry: Entry, seed: int | None) -> Path:
    return out / "runs" / entry.name / (f"seed{seed}" if seed is not None else "")


def trained_in(out: Path, record: Mapping[str, Any]) -> Path:
    """The folder that trained a record's run (its checkpoint and metrics.jsonl): out/runs/ENTRY/seedK, or for a
    copy its source's (reused_from is relative to the suites' parent folder)."""
    if "reused_from" in record:
        return out.parent / record["reused_from"]
    return out / "runs" / record["entry"] / f"seed{record['seed']}"


def load_record(path: Path) -> RunRecord:
    record: RunRecord = json.loads(Path(path).read_text())
    return record


def record_paths(out: Path, entry: Entry) -> list[Path]:
    """The records of `entry` on disk: every seed's (in seed order) for a trained entry."""
    if not entry.trained:
        return [p for p in [run_dir(out, entry, None) / RECORD] if p.exists()]
    found = [p for p in (out / "runs" / entry.name).glob(f"seed*/{RECORD}") if p.parent.name[4:].isdigit()]
    return sorted(found, key=lambda p: int(p.parent.name[4:]))


def finished_records(out: Path, suite: Suite) -> list[RunRecord]:
    """Every record of `suite`'s entries on disk, in suite order and then by seed, copies first brought up to date
    with their sources: the reports show each finished run, those of entries this process skips (`--only`) or has
    not reached, of seeds past its `--seeds`, or that a suite process beside it finished."""
    return [refreshed(entry, path, root=out.parent) for entry in suite.entries for path in record_paths(out, entry)]


SAME_RUN = ("config", "model_revision", "data_digest", "device")  # a record's identity: what its run trained


def refreshed(entry: Entry, path: Path, *, root: Path) -> RunRecord:
    """The record at `path`; a copy is first brought up to date with its source (rescored since, say), while the
    source is still the run it copied (retrained since, it is another run: the copy stays as it is)."""
    from simdata.storage import write_json_atomic

    record = load_record(path)
    source = root / record.get("reused_from", "") / RECORD
    found = load_record(source) if "reused_from" in record and source.is_file() else None
    if found is not None and all(found.get(k) == record.get(k) for k in SAME_RUN):
        fresh: RunRecord = {"suite": record["suite"], **reused_record(entry, source, found, root=root)}
        if fresh != record:
            write_json_atomic(path, fresh)
            record = fresh
    return record


def reused_record(entry: Entry, path: Path, found: RunRecord, *, root: Path) -> RunRecord:
    """`found` (the record at `path`) under this entry's name, saying where it came from (its machine, times and
    memory are the source's)."""
    kept = {k: v for k, v in found.items() if k != "suite"}
    return {**kept, "entry": entry.name, "overrides": list(entry.overrides), "paper": entry.paper,  # type: ignore[typeddict-item]
            "reused_from": os.path.relpath(path.parent, root)}  # fmt: skip


PAUSE_FACTOR, PAUSE_MIN_S = 20.0, 600.0  # slower than the run's median by this (contention: 5-10x) and this long


def training_clock(rows: Sequence[Mapping[str, Any]]) -> list[float]:
    """Seconds trained by each row (in order) of a run's metrics rows that have "elapsed_s" and "step", over all its
    sessions: elapsed_s restarts at each --resume, so a session's clock starts from where the previous one ended.
    An interval between rows whose steps took over PAUSE_FACTOR times the run's median and that lasted over
    PAUSE_MIN_S was spent stopped, not training (SIGSTOP, a laptop asleep), and counts at the median rate."""
    intervals, last_s, last_step = [], 0.0, 0
    for r in rows:
        elapsed = r["elapsed_s"]
        intervals.append((elapsed - last_s if elapsed >= last_s else elapsed, max(r["step"] - last_step, 1)))
        last_s, last_step = elapsed, r["step"]  # a smaller elapsed_s: a new session began
    rate = statistics.median(s / n for s, n in intervals) if intervals else 0.0
    clock, total = [], 0.0
    for seconds, steps in intervals:
        stopped = seconds > PAUSE_MIN_S and seconds > PAUSE_FACTOR * rate * steps
        total += rate * steps if stopped else seconds
        clock.append(total)
    return clock


def training_seconds(run: Path) -> float:
    """Seconds the run in folder `run` trained, over all its sessions (a resumed run's own wall time would miss the
    earlier ones)."""
    rows = [r for r in read_metrics(run) if "elapsed_s" in r]
    return (training_clock(rows) or [0.0])[-1]


def last_samples_per_s(run: Path) -> float | None:
    rows = [r for r in read_metrics(run) if "samples_per_s" in r]  # training steps, not validations
    return rows[-1]["samples_per_s"] if rows else None


def mean_std(values: list[float], digits: int = 1) -> str:
    """A table cell: 'mean ± sample std' over seeds, the mean alone for one value, '–' for none."""
    if not values:
        return "–"
    mean = f"{statistics.fmean(values):.{digits}f}"
    return f"{mean} ± {statistics.stdev(values):.{digits}f}" if len(values) > 1 else mean


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}, Python {platform.python_version()}"
