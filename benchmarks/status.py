"""`fiptr-bench --status`: where a suite stands, read from its folder alone (nothing trains, nothing is written).

Each run of the suite's entries and seeds is one of: finished (its test VPQ), reused (a copy of another suite's
run), stale (a record, or a checkpoint, this code would not continue: `benchmarks.runner.stale_reason`), training,
scoring or stopped (a run folder without a record: its step, and its last validation, which its checkpoint was
written with), to reuse (another suite finished its config), to train, to score (a reference predictor), or beyond
--seeds (a folder this command leaves alone). The training time left is each run's steps still to train (a stopped
run resumes from its checkpoint; a stale one is retrained from scratch once deleted, unless another suite finished
its config) at its pace so far: its own, else the mean of its entry's other runs here, else of its track's runs
here, else the median of its track's runs in the suites beside it (same dataset and device).
"""

from __future__ import annotations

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

LIVE_S = 600.0  # a run folder none of whose files changed for this long is not training now (it logs every 10 steps,
# and its longest silence, the final validation and the test-split scoring, takes minutes on `small`)


@dataclass(frozen=True)
class RunStatus:
    """One run of a suite. steps: what it trains; step: its last logged training step; checkpoint: its last
    validation's step where it has a checkpoint (what a resumed run starts from); left: the steps it still has to
    train; vpq: (near, far) percent, the test split's for a record, else that of the last validation, at step
    validated; seconds_per_step: its training pace (None when unknown)."""

    entry: Entry
    seed: int | None
    state: str
    steps: int = 0
    step: int = 0
    checkpoint: int = 0
    left: int = 0
    vpq: tuple[float, float] | None = None
    validated: int | None = None
    seconds_per_step: float | None = None
    note: str = ""


def suite_status(out: Path, suite: Suite, *, preset: str, seeds: int, steps: int | None, device: str = "cpu",
                 digest: str | None = None, now: float | None = None) -> list[RunStatus]:  # fmt: skip
    """Every run of `suite` in `out`: seeds 0 to `seeds` - 1 of each trained entry and any later seed on disk.
    `digest` (the dataset's: `simdata.storage.dataset_digest`) finds the runs another suite finished and the paces of
    a track's runs; None: out/data's if there, else the one most of the current runs of the suites beside it have."""
    now = time.time() if now is None else now
    current = current_records(out.parent, preset, device)
    digest = digest or data_digest(out / "data") or most_common([r.get("data_digest") for r in current])
    found = []
    for entry in suite.entries:
        if not entry.trained:
            found.append(reference_status(out, entry, preset=preset, digest=digest))
            continue
        on_disk = {int(p.name[4:]) for p in (out / "runs" / entry.name).glob("seed*") if p.name[4:].isdigit()}
        for seed in sorted(set(range(seeds)) | on_disk):
            found.append(run_status(out, entry, seed, preset=preset, seeds=seeds, steps=steps, device=device,
                                    digest=digest, now=now))  # fmt: skip
    same_data = [r for r in current if r.get("data_digest") == digest]
    return with_estimated_pace(found, elsewhere=track_paces(same_data))


def reference_status(out: Path, entry: Entry, *, preset: str, digest: str | None) -> RunStatus:
    from benchmarks.runner import stale_reason

    path = run_dir(out, entry, None) / RECORD
    if not path.exists():
        return RunStatus(entry, None, "to score")
    record = load_record(path)
    why = stale_reason(entry, record, path, preset=preset, steps=None, digest=digest)
    note = f"{why}; rescored once its folder is deleted" if why else ""
    return RunStatus(entry, None, "stale" if why else "finished", vpq=test_vpq(record, path), note=note)


def run_status(out: Path, entry: Entry, seed: int, *, preset: str, seeds: int, steps: int | None, device: str,
               digest: str | None, now: float) -> RunStatus:  # fmt: skip
    from benchmarks.runner import RUN_CONFIG, stale_reason
    from fiptr.checkpoint import CHECKPOINT, config_difference
    from fiptr.config import read_run_config
    from simdata.config import to_dict

    folder = run_dir(out, entry, seed)
    run = entry.run_config(preset, seed, steps)
    if (folder / RECORD).exists():
        record = load_record(folder / RECORD)
        vpq = test_vpq(record, folder / RECORD)
        why = stale_reason(entry, record, folder / RECORD, preset=preset, steps=steps, digest=digest)
        if why is not None:
            if seed >= seeds:
                return RunStatus(entry, seed, "stale", vpq=vpq, note=f"{why}; beyond --seeds {seeds}: not retrained")
            same = identical_finished(out, run, device=device, preset=preset, digest=digest)
            if same:
                return RunStatus(entry, seed, "stale", vpq=vpq, note=f"{why}; then {same}")
            return RunStatus(entry, seed, "stale", steps=run.train.steps, left=run.train.steps, vpq=vpq, note=why)
        state, note = ("reused", f"from {record['reused_from']}") if "reused_from" in record else ("finished", "")
        same_device = record.get("device", "cpu") == device  # another device's pace says nothing of this one's
        pace = pace_of_record(record) if same_device else None
        return RunStatus(entry, seed, state, vpq=vpq, seconds_per_step=pace, note=note)
    if seed >= seeds:
        return RunStatus(entry, seed, "beyond --seeds", note=f"not trained by --seeds {seeds}")
    if (folder / RUN_CONFIG).exists() or (folder / METRICS).exists():
        config = read_run_config(folder / RUN_CONFIG) if (folder / RUN_CONFIG).exists() else run
        if config != run and (folder / CHECKPOINT).exists():
            other = config_difference(to_dict(config), run)
            note = f"its checkpoint trains another config ({other}), which the suite's --resume refuses"
            return RunStatus(entry, seed, "stale", steps=run.train.steps, left=run.train.steps, note=note)
        return under_way(entry, seed, folder, run.train.steps, now=now)
    same = identical_finished(out, run, device=device, preset=preset, digest=digest)
    if same:
        return RunStatus(entry, seed, "to reuse", note=same.removeprefix("reused: "))
    note = identical_under_way(out, folder, run, now=now)
    return RunStatus(entry, seed, "to train", steps=run.train.steps, left=run.train.steps, note=note)


def under_way(entry: Entry, seed: int, folder: Path, steps: int, *, now: float) -> RunStatus:
    """A run folder without a record: training (or, past its last step, validating and scoring) while its files
    change, else stopped, to resume from its checkpoint (a run without one starts again from step 0)."""
    from fiptr.checkpoint import CHECKPOINT

    rows = read_metrics(folder) if (folder / METRICS).exists() else []
    step = max((r["step"] for r in rows if "elapsed_s" in r), default=0)
    vals = [r for r in rows if r.get("split") == "val"]
    checkpoint = vals[-1]["step"] if vals and (folder / CHECKPOINT).exists() else 0
    vpq = (100 * vals[-1]["vpq_near"], 100 * vals[-1]["vpq_far"]) if vals else None
    validated = vals[-1]["step"] if vals else None
    pace = training_seconds(folder) / step if step else None
    live = is_live(folder, now)
    state = ("scoring" if step >= steps else "training") if live else "stopped"
    left = max(steps - (step if live else checkpoint), 0)
    return RunStatus(entry, seed, state, steps=steps, step=step, checkpoint=checkpoint, left=left, vpq=vpq,
                     validated=validated, seconds_per_step=pace)  # fmt: skip


def is_live(folder: Path, now: float) -> bool:
    return any(now - p.stat().st_mtime < LIVE_S for p in folder.iterdir() if p.is_file())


def identical_finished(out: Path, run: RunConfig, *, device: str, preset: str, digest: str | None) -> str:
    """'reused: same as SUITE/runs/ENTRY/seedK' where a suite beside `out` finished `run`
    (`benchmarks.runner.find_identical_run`), else ''."""
    from benchmarks.runner import find_identical_run

    same = find_identical_run(out.parent, run, device=device, preset=preset, digest=digest) if digest else None
    return f"reused: same as {same[0].parent.relative_to(out.parent).as_posix()}" if same else ""


def identical_under_way(out: Path, folder: Path, run: RunConfig, *, now: float) -> str:
    """'same config under way in FOLDER: reused if it finishes first' where another run folder beside `out` (or in
    it) is training `run` now, else ''."""
    from benchmarks.runner import RUN_CONFIG
    from fiptr.config import read_run_config

    for config in sorted(out.parent.glob(f"*/runs/**/{RUN_CONFIG}")):
        other = config.parent
        if other != folder and not (other / RECORD).exists() and is_live(other, now):
            if read_run_config(config) == run:
                return (
                    f"same config under way in {other.relative_to(out.parent).as_posix()}: reused if it finishes first"
                )
    return ""


def test_vpq(record: RunRecord, path: Path) -> tuple[float, float]:
    metrics = record.get("metrics") if isinstance(record, dict) else None
    if not isinstance(metrics, dict) or not all(
        isinstance(metrics.get(k), float | int) for k in ("vpq_near", "vpq_far")
    ):
        raise ValueError(f"{path}: expected a record whose metrics have vpq_near and vpq_far")
    return 100 * metrics["vpq_near"], 100 * metrics["vpq_far"]


def pace_of_record(record: RunRecord) -> float | None:
    """Seconds per step of a record's run (None for a record without the fields)."""
    config, seconds = record.get("config"), record.get("train_seconds")
    steps = config.get("train", {}).get("steps") if isinstance(config, dict) else None
    if not isinstance(steps, int) or not isinstance(seconds, float | int):
        return None
    return seconds / steps if steps > 0 and seconds > 0 else None


def current_records(root: Path, preset: str, device: str) -> list[RunRecord]:
    """The records of the trained runs in the suites under `root` that this code would train: this preset, this
    model revision, this device, copies left out."""
    from fiptr.model import MODEL_REVISION

    records = [load_record(p) for p in sorted(root.glob(f"*/runs/**/{RECORD}"))]
    return [r for r in records if isinstance(r, dict) and "reference" not in r and "reused_from" not in r
            and r.get("preset") == preset and r.get("model_revision", 1) == MODEL_REVISION
            and r.get("device", "cpu") == device]  # fmt: skip


def data_digest(folder: Path) -> str | None:
    from simdata.storage import MANIFEST, dataset_digest, read_manifest

    return dataset_digest(read_manifest(folder)) if (folder / MANIFEST).exists() else None


def most_common(values: list[str | None]) -> str | None:
    counts = Counter(v for v in values if v is not None).most_common(2)
    return counts[0][0] if counts and (len(counts) == 1 or counts[0][1] > counts[1][1]) else None


def track_paces(records: list[RunRecord]) -> dict[str, float]:
    """The median training pace (seconds per step) of each track's runs among `records` (of one device:
    `current_records`; the median: a run that shared the CPU with other work can be several times slower)."""
    paces: dict[str, list[float]] = {}
    for record in records:
        pace = pace_of_record(record)
        if pace is not None and "track" in record:
            paces.setdefault(record["track"], []).append(pace)
    return {track: statistics.median(p) for track, p in paces.items()}


def with_estimated_pace(runs: list[RunStatus], *, elsewhere: dict[str, float]) -> list[RunStatus]:
    """A run with steps left and no pace of its own takes the mean of its entry's other runs, else of its track's
    here, else its track's in `elsewhere` (stale runs left out: another revision's or config's pace)."""
    known = [r for r in runs if r.seconds_per_step is not None and r.state != "stale"]

    def mean_pace(same: list[RunStatus]) -> float | None:
        return statistics.fmean(r.seconds_per_step for r in same) if same else None  # type: ignore[misc]

    out = []
    for r in runs:
        if r.left > 0 and r.seconds_per_step is None:
            pace = mean_pace([k for k in known if k.entry.name == r.entry.name])
            pace = pace or mean_pace([k for k in known if k.entry.track == r.entry.track])
            r = replace(r, seconds_per_step=pace or elsewhere.get(r.entry.track))
        out.append(r)
    return out


def seconds_left(run: RunStatus) -> float | None:
    """Training seconds the run has left: 0 with no steps left, None for an unknown pace."""
    if run.left == 0:
        return 0.0
    return None if run.seconds_per_step is None else run.left * run.seconds_per_step


def training_left(runs: list[RunStatus]) -> tuple[float, int]:
    """The training seconds `runs` have left where their pace is known, and how many are of unknown pace."""
    lefts = [seconds_left(r) for r in runs]
    return sum(s for s in lefts if s is not None), sum(s is None for s in lefts)


def unknown_pace(unknown: int) -> str:
    return f" (and {unknown} run(s) of unknown pace)" if unknown else ""


def duration(seconds: float | None) -> str:
    if seconds is None:
        return "unknown"
    if seconds < 60:
        return "< 1 min"
    return f"{seconds / 60:.0f} min" if seconds < 90 * 60 else f"{seconds / 3600:.1f} h"


def status_report(runs: list[RunStatus]) -> str:
    """A Markdown table of `runs` and a line that counts them and sums the training time left."""
    lines = ["| entry | seed | state | progress | VPQ near / far | training left |", "|---|---|---|---|---|---|"]
    for r in runs:
        if r.state in ("training", "scoring", "stopped"):
            progress = f"step {r.step:,} of {r.steps:,}, checkpoint {r.checkpoint:,}"
        else:
            progress = f"{r.left:,} steps to train" if r.left else "–"
        vpq = "–" if r.vpq is None else f"{r.vpq[0]:.1f} / {r.vpq[1]:.1f}"
        if r.vpq is not None:
            vpq += " (test)" if r.validated is None else f" (validation, step {r.validated:,})"
        left = seconds_left(r)
        state = f"{r.state} ({r.note})" if r.note else r.state
        seed = "–" if r.seed is None else str(r.seed)
        lines.append(
            f"| {r.entry.name} | {seed} | {state} | {progress} | {vpq} | {'–' if left == 0 else duration(left)} |"
        )
    counts = Counter(r.state for r in runs)
    known, unknown = training_left(runs)
    total = f"{duration(known)} of training left for one process" + unknown_pace(unknown)
    summary = ", ".join(f"{n} {s}" for s, n in counts.items())
    report = "\n".join(lines) + f"\n\n{len(runs)} runs: {summary}; {total}.\n"
    if counts["stale"]:
        report += (
            "The suite refuses to start beside its stale runs: delete their run folders to train (or score) them "
            "again (`git rm -r` where committed), or pass --report to rebuild the reports as they are.\n"
        )
    return report
