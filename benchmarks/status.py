"""`fiptr-bench --status`: where a suite stands, read from its folder alone (nothing trains, nothing is written).

Each run of the suite's entries and seeds is finished (its test VPQ), reused (a copy of another suite's run), stale
(a record this code would not train: `benchmarks.runner.stale_reason`), training or stopped (a run folder without
a record: its step, its last validation, which its checkpoint was written with), to reuse (another suite finished
its config) or to train. The training time left is each unfinished run's remaining steps (a stale run's all, since
the suite refuses to start until it is deleted and retrained, unless another suite finished its config) at its
pace so far: its own, else the mean of its entry's other runs in this folder, else of its track's runs here, else
the median of its track's runs in the suites beside it (on the same dataset).
"""

from __future__ import annotations

import json
import statistics
import time
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from benchmarks.records import RECORD, RunRecord, load_record, run_dir, training_seconds
from benchmarks.suites import Entry, Suite
from fiptr.metrics_log import METRICS, read_metrics

if TYPE_CHECKING:
    from fiptr.config import RunConfig

LIVE_S = 600.0  # a run whose metrics.jsonl changed this recently is taken to be training now (it logs every few s)
UNFINISHED = ("training", "stopped", "to train", "stale")


@dataclass(frozen=True)
class RunStatus:
    """One run of a suite. step: for a run under way or stopped, its last logged step; checkpoint: its last
    validation's step (what a resumed run starts from); vpq: (near, far) percent, the test split's for a finished
    run, else the last validation's; seconds_per_step: its training pace (None when unknown)."""

    entry: Entry
    seed: int | None
    state: str  # finished, reused, stale, training, stopped, to reuse, to train, to score
    steps: int = 0
    step: int = 0
    checkpoint: int = 0
    vpq: tuple[float, float] | None = None
    seconds_per_step: float | None = None
    note: str = ""


def suite_status(out: Path, suite: Suite, *, preset: str, seeds: int, steps: int | None, device: str = "cpu",
                 digest: str | None = None, now: float | None = None) -> list[RunStatus]:  # fmt: skip
    """Every run of `suite` in `out`: seeds 0 to `seeds` - 1 of each trained entry and any later seed on disk.
    `digest` (the dataset's: `simdata.storage.dataset_digest`) finds the runs another suite finished and the paces of
    a track's runs; None: out/data's if there, else the one most of the current runs of the suites beside it have."""
    now = time.time() if now is None else now
    current = current_records(out.parent, preset)
    digest = digest or data_digest(out / "data") or most_common([r.get("data_digest") for r in current])
    found = []
    for entry in suite.entries:
        on_disk = {int(p.name[4:]) for p in (out / "runs" / entry.name).glob("seed*") if p.name[4:].isdigit()}
        for seed in sorted(set(range(seeds)) | on_disk) if entry.trained else [None]:
            found.append(run_status(out, entry, seed, preset=preset, steps=steps, device=device, digest=digest,
                                    now=now))  # fmt: skip
    return with_estimated_pace(found, elsewhere=track_paces([r for r in current if r.get("data_digest") == digest]))


def run_status(out: Path, entry: Entry, seed: int | None, *, preset: str, steps: int | None, device: str,
               digest: str | None, now: float) -> RunStatus:  # fmt: skip
    from benchmarks.runner import RUN_CONFIG, stale_reason

    folder = run_dir(out, entry, seed)
    record = load_record(folder / RECORD) if (folder / RECORD).exists() else None
    run = entry.run_config(preset, seed, steps) if seed is not None else None
    if record is not None:
        vpq = (100 * record["metrics"]["vpq_near"], 100 * record["metrics"]["vpq_far"])
        why = stale_reason(entry, record, folder / RECORD, preset=preset, steps=steps, digest=digest)
        if why is not None:
            same = identical_finished(out, run, device=device, preset=preset, digest=digest)
            if run is None or same:  # nothing to train once it is deleted
                return RunStatus(entry, seed, "stale", vpq=vpq, note=f"{why}; then {same}" if same else why)
            return RunStatus(entry, seed, "stale", steps=run.train.steps, vpq=vpq, note=why)
        state, note = ("reused", f"from {record['reused_from']}") if "reused_from" in record else ("finished", "")
        return RunStatus(entry, seed, state, vpq=vpq, seconds_per_step=pace_of_record(record), note=note)
    if run is None:
        return RunStatus(entry, seed, "to score")
    if (folder / METRICS).exists():
        rows = read_metrics(folder)
        config = folder / RUN_CONFIG
        total = json.loads(config.read_text())["train"]["steps"] if config.exists() else run.train.steps
        step = max((r["step"] for r in rows if "elapsed_s" in r), default=0)
        vals = [r for r in rows if r.get("split") == "val"]
        live = now - (folder / METRICS).stat().st_mtime < LIVE_S
        return RunStatus(entry, seed, "training" if live else "stopped", steps=total, step=step,
                         checkpoint=vals[-1]["step"] if vals else 0,
                         vpq=(100 * vals[-1]["vpq_near"], 100 * vals[-1]["vpq_far"]) if vals else None,
                         seconds_per_step=training_seconds(folder) / step if step else None)  # fmt: skip
    same = identical_finished(out, run, device=device, preset=preset, digest=digest)
    if same:
        return RunStatus(entry, seed, "to reuse", note=same.removeprefix("reused: "))
    return RunStatus(entry, seed, "to train", steps=run.train.steps, note=identical_under_way(out, run))


def identical_finished(out: Path, run: RunConfig | None, *, device: str, preset: str, digest: str | None) -> str:
    """'reused: same as SUITE/runs/ENTRY/seedK' where a suite beside `out` finished `run`
    (`benchmarks.runner.find_identical_run`), else ''."""
    from benchmarks.runner import find_identical_run

    if run is None or digest is None:
        return ""
    same = find_identical_run(out.parent, run, device=device, preset=preset, digest=digest)
    return f"reused: same as {same[0].parent.relative_to(out.parent).as_posix()}" if same else ""


def identical_under_way(out: Path, run: RunConfig) -> str:
    """'same config under way in FOLDER: reused if it finishes first' where a run folder without a record beside
    `out` (or in it) trains `run`, else ''."""
    from benchmarks.runner import RUN_CONFIG
    from fiptr.checkpoint import same_config

    for config in sorted(out.parent.glob(f"*/runs/*/seed*/{RUN_CONFIG}")):
        if not (config.parent / RECORD).exists() and same_config(json.loads(config.read_text()), run):
            where = config.parent.relative_to(out.parent).as_posix()
            return f"same config under way in {where}: reused if it finishes first"
    return ""


def pace_of_record(record: RunRecord) -> float | None:
    steps = record.get("config", {}).get("train", {}).get("steps")
    return record["train_seconds"] / steps if steps and record.get("train_seconds") else None


def current_records(root: Path, preset: str) -> list[RunRecord]:
    """The records of the trained runs in the suites under `root` that this code would train: this preset, this
    model revision, copies left out."""
    from fiptr.model import MODEL_REVISION

    records = [load_record(p) for p in sorted(root.glob(f"*/runs/*/seed*/{RECORD}"))]
    return [r for r in records if "reused_from" not in r and r.get("preset") == preset
            and r.get("model_revision", 1) == MODEL_REVISION]  # fmt: skip


def data_digest(folder: Path) -> str | None:
    from simdata.storage import MANIFEST, dataset_digest, read_manifest

    return dataset_digest(read_manifest(folder)) if (folder / MANIFEST).exists() else None


def most_common(values: list[str | None]) -> str | None:
    counts = Counter(v for v in values if v is not None).most_common(2)
    return counts[0][0] if counts and (len(counts) == 1 or counts[0][1] > counts[1][1]) else None


def track_paces(records: list[RunRecord]) -> dict[str, float]:
    """The median training pace (seconds per step) of each track's runs among `records` (the median: a run that
    shared the CPU with other work can be several times slower)."""
    paces: dict[str, list[float]] = {}
    for record in records:
        pace = pace_of_record(record)
        if pace is not None:
            paces.setdefault(record["track"], []).append(pace)
    return {track: statistics.median(p) for track, p in paces.items()}


def with_estimated_pace(runs: list[RunStatus], *, elsewhere: dict[str, float]) -> list[RunStatus]:
    """A run of unknown pace takes the mean of its entry's other runs, else of its track's here, else of its track's
    in `elsewhere` (stale runs excluded: another revision's pace)."""
    known = [r for r in runs if r.seconds_per_step is not None and r.state != "stale"]

    def mean_pace(same: list[RunStatus]) -> float | None:
        return statistics.fmean(r.seconds_per_step for r in same) if same else None  # type: ignore[misc]

    out = []
    for r in runs:
        if r.state in UNFINISHED and r.seconds_per_step is None:
            pace = mean_pace([k for k in known if k.entry.name == r.entry.name])
            pace = pace or mean_pace([k for k in known if k.entry.trained and k.entry.track == r.entry.track])
            pace = pace or elsewhere.get(r.entry.track)
            r = replace(r, seconds_per_step=pace)
        out.append(r)
    return out


def seconds_left(run: RunStatus) -> float | None:
    """Training seconds the run has left (from its last step: a stopped run resumes from its checkpoint, a little
    earlier), 0 for a run with nothing to train, None for an unknown pace."""
    if run.state not in UNFINISHED:
        return 0.0
    done = run.step if run.state in ("training", "stopped") else 0
    return None if run.seconds_per_step is None else max(run.steps - done, 0) * run.seconds_per_step


def duration(seconds: float | None) -> str:
    if seconds is None:
        return "unknown"
    return f"{seconds / 60:.0f} min" if seconds < 90 * 60 else f"{seconds / 3600:.1f} h"


def status_report(runs: list[RunStatus]) -> str:
    """A Markdown table of `runs` and a line that counts them and sums the training time left."""
    lines = ["| entry | seed | state | progress | VPQ near / far | training left |", "|---|---|---|---|---|---|"]
    for r in runs:
        if r.state in ("training", "stopped"):
            progress = f"step {r.step:,} of {r.steps:,}, checkpoint {r.checkpoint:,}"
        else:
            progress = f"{r.steps:,} steps" if r.state == "to train" else "–"
        vpq = "–" if r.vpq is None else f"{r.vpq[0]:.1f} / {r.vpq[1]:.1f}"
        if r.vpq is not None:
            vpq += " (test)" if r.state in ("finished", "reused", "stale") else f" (validation, step {r.checkpoint:,})"
        left = seconds_left(r)
        state = f"{r.state} ({r.note})" if r.note else r.state
        seed = "–" if r.seed is None else str(r.seed)
        lines.append(
            f"| {r.entry.name} | {seed} | {state} | {progress} | {vpq} | {'–' if left == 0 else duration(left)} |"
        )
    counts = {s: sum(r.state == s for r in runs) for s in dict.fromkeys(r.state for r in runs)}
    lefts = [seconds_left(r) for r in runs]
    unknown = sum(s is None for s in lefts)
    total = f"{duration(sum(s for s in lefts if s is not None))} of training left for one process"
    total += f" (and {unknown} run(s) of unknown pace)" if unknown else ""
    summary = ", ".join(f"{n} {s}" for s, n in counts.items())
    report = "\n".join(lines) + f"\n\n{len(runs)} runs: {summary}; {total}.\n"
    if counts.get("stale"):
        report += ("The suite refuses to start beside its stale runs: delete their run folders to retrain them "
                   "(`git rm -r` where committed), or pass --report to rebuild the reports as they are.\n")  # fmt: skip
    return report
