"""Running a suite: every entry trained (a child `fiptr train --config` per run, so each run's peak memory is its
own) and scored on the test split, one record per run, the reports rewritten after each.

DIR/runs/ENTRY/seedK/ holds a run (run.json, train.log, metrics.jsonl, checkpoint.pt) and, once scored, record.json;
the suite skips runs that have a record and resumes a run that has only a checkpoint, so a killed suite continues
where it stopped. It refuses to start where an entry it runs has a record that it would not train (another model
revision or config, another dataset), which it would otherwise skip as finished and report as if comparable. The
reports are rebuilt from every record on disk, so two processes may run parts of one suite (`only`, `first_seed`). A
run that some suite beside DIR (a folder of DIR's parent) has already finished with the same config, seed, dataset
and device (the default model is an entry of every ablation suite) is not trained again: its record is copied, with
`reused_from` naming it.
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from benchmarks.records import (
    RECORD,
    RunRecord,
    finished_records,
    last_samples_per_s,
    load_record,
    machine,
    record_paths,
    require_runs,
    reused_record,  # fmt: skip
    run_dir,
    training_seconds,
)
from benchmarks.reports import write_reports
from benchmarks.suites import SPEED, Entry, Suite
from fiptr.errors import ChildFailed
from simdata.storage import MANIFEST, dataset_digest, read_manifest, write_json_atomic

if TYPE_CHECKING:
    from fiptr.config import RunConfig

RUN_CONFIG = "run.json"  # the RunConfig a run trains, for its child `fiptr train --config`


def run_suite(suite: Suite, *, preset: str, out: Path, data: Path | None = None, device: str = "cpu",
              seeds: int | None = None, first_seed: int = 0, steps: int | None = None, progress: bool = True,
              only: tuple[str, ...] = (), report_only: bool = False,
              on_record: Callable[[str], None] | None = None) -> list[RunRecord]:  # fmt: skip
    """Run (or resume) `suite` (`seeds` per trained entry: first_seed to seeds - 1); return every finished run's
    record, in suite order (`finished_records`). With `only`, run just those entries (the reports still show every
    entry's finished runs); with `first_seed`, only the later seeds, so that a second process can train them while
    another trains the earlier ones; with `report_only`, none: the reports are rebuilt from the finished runs (the
    qualitative pictures too when `data` is given). `on_record(message)` is called after each new record and
    after the pictures, once the reports are written (`fiptr-bench --commit` commits there)."""
    if suite is SPEED:
        raise ValueError("the speed suite measures, it trains nothing: run it with benchmarks.speed_suite")
    if report_only:
        require_runs(out)
    check_only(suite, only)
    seeds = seeds or suite.seeds
    if not 0 <= first_seed < seeds:
        raise ValueError(f"--first-seed {first_seed}: expected 0 to {seeds - 1} (--seeds {seeds} trains seeds 0 to "
                         f"{seeds - 1})")  # fmt: skip
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    steps = steps or suite.steps
    entries = [e for e in suite.entries if not only or e.name in only]
    if data is None and not report_only:  # what needs no digest is refused before a dataset is generated for it
        refuse_stale_runs(out, entries, preset=preset, steps=steps, digest=None)
    data = suite_dataset(out, data, preset, progress=progress, report_only=report_only)
    digest = dataset_digest(read_manifest(data)) if data is not None and not report_only else None
    jobs = [(e, k) for e in suite.entries for k in (range(first_seed, seeds) if e.trained else [None])]
    if not report_only:
        assert digest is not None
        refuse_stale_runs(out, entries, preset=preset, steps=steps, digest=digest)
    bar = tqdm(jobs, desc=f"bench {suite.name}", unit="run", disable=not progress, dynamic_ncols=True)
    for entry, seed in bar:
        folder = run_dir(out, entry, seed)
        bar.set_postfix(run=f"{entry.name}" + (f" seed {seed}" if seed is not None else ""))
        if (folder / RECORD).exists() or report_only or (only and entry.name not in only):
            continue
        assert data is not None and digest is not None
        folder.mkdir(parents=True, exist_ok=True)
        if seed is not None:
            run = entry.run_config(preset, seed, steps)
            same = find_identical_run(out.parent, run, device=device, preset=preset, digest=digest)
            if same is not None:
                record = reused_record(entry, *same, root=out.parent)
            else:
                record = train_and_score(entry, seed, run=run, data=data, digest=digest, folder=folder,
                                         device=device)  # fmt: skip
        else:
            record = score_reference(entry, data, digest)
        write_json_atomic(folder / RECORD, {"suite": suite.name, "preset": preset, "machine": machine(), **record})
        write_reports(out, suite, finished_records(out, suite))
        if on_record is not None:
            on_record(f"bench {suite.name} ({preset}): {entry.name}" + (f" seed {seed}" if seed is not None else ""))
    from benchmarks.plots import write_qualitative

    pictures = write_qualitative(out, data, device=device) if data is not None else []
    records = finished_records(out, suite)
    write_reports(out, suite, records)  # after the pictures, which it links
    if on_record is not None and (pictures or report_only):
        on_record(f"bench {suite.name} ({preset}): " + ("reports" if report_only else "qualitative pictures"))
    return records


def check_only(suite: Suite, only: tuple[str, ...]) -> None:
    unknown = sorted(set(only) - {e.name for e in suite.entries})
    if unknown:
        raise ValueError(f"--only: suite {suite.name} has no entry {unknown[0]!r}; its entries: "
                         f"{', '.join(e.name for e in suite.entries)}")  # fmt: skip


def stale_runs(out: Path, entries: list[Entry], *, preset: str, steps: int | None,
               digest: str | None) -> list[str]:  # fmt: skip
    """The finished runs of `entries` in `out` (every seed on disk, since the reports average them all) that this
    command would not train, each as 'FOLDER (why)' (`stale_reason`)."""
    found = []
    for entry in entries:
        for path in record_paths(out, entry):
            why = stale_reason(entry, load_record(path), path, preset=preset, steps=steps, digest=digest)
            if why is not None:
                found.append(f"{path.parent.relative_to(out).as_posix()} ({why})")
    return found


def stale_reason(entry: Entry, record: RunRecord, path: Path, *, preset: str, steps: int | None,
                 digest: str | None) -> str | None:  # fmt: skip
    """Why this command would not train the run of `record` (at `path`), or None: a trained run of another model
    revision (a record without one predates revision 2) or of another config (steps included:
    `entry.run_config(preset, seed, steps)`), or, unless `digest` is None, any run scored on a dataset of another
    digest (records that predate digests are taken as they are)."""
    from fiptr.checkpoint import config_difference
    from fiptr.model import MODEL_REVISION

    revision = record.get("model_revision", 1)
    if entry.trained and revision != MODEL_REVISION:
        return f"model revision {revision}; this code trains revision {MODEL_REVISION}"
    if entry.trained:
        seed = int(path.parent.name[len("seed") :])
        config = config_difference(record.get("config"), entry.run_config(preset, seed, steps))
        if config:
            return f"another config: {config}"
    if digest is not None and record.get("data_digest", digest) != digest:
        return f"dataset {record['data_digest'][:12]}; this command's is {digest[:12]}"
    return None


def refuse_stale_runs(out: Path, entries: list[Entry], *, preset: str, steps: int | None,
                      digest: str | None) -> None:  # fmt: skip
    """Before anything trains: a stale run would be skipped as finished and reported beside the new ones."""
    stale = stale_runs(out, entries, preset=preset, steps=steps, digest=digest)
    if stale:
        raise ValueError(
            f"{out}: {len(stale)} finished run(s) of the entries this command runs that it would not train, which "
            f"it would skip and report beside the new ones: {'; '.join(stale)}. Delete those run folders to "
            "retrain them (`git rm -r` where committed: the history keeps them; then `rm -r` what git ignores, a "
            "checkpoint among it), or pass --report to rebuild the reports from the runs as they are"
        )


def suite_dataset(out: Path, data: Path | None, preset: str, *, progress: bool, report_only: bool) -> Path | None:
    """The dataset a suite trains and scores on: `data`; else, unless the suite only rebuilds its reports (which
    need none), the preset's dataset in out/data, generated (or its generation resumed) unless it is there."""
    if data is not None:
        return Path(data)
    if report_only:
        return None
    root = out / "data"
    if not (root / MANIFEST).exists():
        from simdata.config import DATA_PRESETS
        from simdata.generate import generate_dataset

        generate_dataset(DATA_PRESETS[preset], root, workers=max(1, min(os.cpu_count() or 1, 8)), preset=preset,
                         progress=progress)  # fmt: skip
    return root


def train_argv(run_config: Path, *, data: Path, folder: Path, device: str, resume: bool) -> list[str]:
    """The child `fiptr train` of a run: the whole config from its file, never re-parsed from flags."""
    return ["fiptr", "train", "--config", str(run_config), "--data", str(data), "--out", str(folder), "--device",
            device, "--quiet"] + (["--resume"] if resume else [])  # fmt: skip


def find_identical_run(root: Path, run: RunConfig, *, device: str, preset: str,
                       digest: str) -> tuple[Path, RunRecord] | None:  # fmt: skip
    """A finished run of any suite under `root` (the suites' common parent) that trained exactly `run`: its
    record's config (the checkpoint's) reads back as the same RunConfig, seed and steps included, of the same model
    revision, on a dataset of digest `digest` (`simdata.storage.dataset_digest`) and the same device. Training is
    deterministic, so the default model (an entry of every ablation suite) is trained once. Records without that
    identity are never reused."""
    from fiptr.checkpoint import same_config
    from fiptr.model import MODEL_REVISION

    for path in sorted(root.glob(f"*/runs/**/{RECORD}")):
        found = load_record(path)
        if "reused_from" in found or found.get("preset") != preset:
            continue  # a copy (name the original) or another preset's
        if (
            found.get("data_digest") == digest
            and found.get("device") == device
            and found.get("model_revision", 1) == MODEL_REVISION
            and same_config(found.get("config"), run)
        ):
            return path, found
    return None


def train_and_score(entry: Entry, seed: int, *, run: RunConfig, data: Path, digest: str, folder: Path,
                    device: str) -> RunRecord:  # fmt: skip
    """Train `run` in a child `fiptr train` (resuming the run in `folder` if it has a checkpoint), then score it."""
    from fiptr.checkpoint import CHECKPOINT, load_checkpoint
    from simdata.config import to_dict

    resumed = (folder / CHECKPOINT).exists()
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / RUN_CONFIG, to_dict(run))
    cmd = train_argv(folder / RUN_CONFIG, data=data, folder=folder, device=device, resume=resumed)
    command = shlex.join(train_argv(folder / RUN_CONFIG, data=data, folder=folder, device=device, resume=False))
    start = time.perf_counter()
    with open(folder / "train.log", "a") as log:
        child = subprocess.Popen([sys.executable, "-m", *cmd], stdout=log, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(child.pid, 0)  # this child's own peak memory (and its loader workers')
    seconds = time.perf_counter() - start
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        raise ChildFailed(f"{shlex.join(cmd)} failed with exit code {code}; see {folder / 'train.log'}")
    metrics = score_checkpoint(folder / CHECKPOINT, data, device)
    state = load_checkpoint(folder / CHECKPOINT).state
    return {"entry": entry.name, "model": run.model.kind, "track": entry.track, "seed": seed,
            "overrides": list(entry.overrides), "command": command, "config": state["config"],
            "model_revision": state["model_revision"], "data_digest": digest, "device": device, "resumed": resumed,
            "train_seconds": training_seconds(folder) or seconds, "samples_per_s": last_samples_per_s(folder),
            "peak_rss_mib": usage.ru_maxrss / 1024, "metrics": metrics, "paper": entry.paper}  # fmt: skip


def score_checkpoint(checkpoint: Path, data: Path, device: str) -> dict[str, Any]:
    """The test-split metrics of a checkpoint, from `fiptr eval` in a child process: it reads the checkpoint
    with the code that wrote it, even when this (long-running) suite process imported an older version."""
    import json

    out = checkpoint.parent / "test.json"
    cmd = [sys.executable, "-m", "fiptr", "eval", "--data", str(data), "--checkpoint", str(checkpoint), "--device",
           device, "--pictures", "0", "--out", str(out), "--quiet"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise ChildFailed(f"scoring {checkpoint} failed (exit code {done.returncode}): {done.stderr[-1500:]}")
    result = json.loads(out.read_text())
    return {k: v for k, v in result.items() if k not in ("predictor", "data", "split")}


def score_reference(entry: Entry, data: Path, digest: str) -> RunRecord:
    from fiptr.baselines.reference import REFERENCE_TRACKS, build_reference_predictor
    from fiptr.evaluate import evaluate
    from simdata.dataset import SimBEVDataset

    assert entry.reference is not None
    ds = SimBEVDataset(data, "test", cameras=False)
    predict = build_reference_predictor(entry.reference, grid=ds.grid, dt_s=ds.config.sim.keyframe_s)
    metrics = evaluate(ds, predict, ds.grid, progress=False)
    return {"entry": entry.name, "reference": entry.reference, "track": REFERENCE_TRACKS[entry.reference],
            "seed": None, "overrides": [], "command": f"fiptr eval --predictor {entry.reference}", "metrics": metrics,
            "paper": entry.paper, "data_digest": digest}  # fmt: skip
