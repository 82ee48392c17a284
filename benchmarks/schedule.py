"""`fiptr-bench --workers N` and `--suite paper`: a suite's runs, or those of every suite of the paper's tables, as
one list of jobs that N worker processes take in turn.

A job is one child `fiptr-bench --suite S --only ENTRY --seeds K+1 --first-seed K` (a suite's reference
predictors go together, as one job), so each run is trained, scored, reported and committed exactly as a suite
process does it, and a killed schedule resumes like a killed suite: rerun the same command. Jobs go seed-major
(every entry's seed 0 before any seed 1, so a table fills in row by row) and suite by suite. A job whose run
another job trains (the default FipTR is an entry of every ablation suite) waits for it and is then reused, not
trained twice. On a CPU, several processes of one thread each finish more runs per hour than one process with
every thread (docs/usage.md measured 1.4x with two on two cores). With `--hours H` a job starts only where its
estimated time (`job_seconds`) ends within H hours of the schedule's start, so that a machine lent for a few hours
is not left with half-trained runs whose checkpoints go with it; the jobs that do not fit are left for a later
command.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import IO

from tqdm import tqdm

from benchmarks.records import RECORD, run_dir
from benchmarks.suites import ABLATIONS, MAIN, Suite
from fiptr.errors import ChildFailed

PAPER = (MAIN, *ABLATIONS)  # `--suite paper`: Table 1, then Tables 2 to 6
LOGS = "logs"  # SUITE_FOLDER/logs/JOB.log: each job's child output (git ignores it)
SCORING_S = 300.0  # beyond a run's training: its last validation and the test split's scoring (a few minutes on
# `small`'s CPU), or a suite's reference predictors' scoring


@dataclass(frozen=True, eq=False)  # a job is itself: two jobs may run one config
class Job:
    """One child suite process. entries: the entries it runs (a suite's reference predictors together, else
    one); seed: the trained entry's seed (None for references); key: its run config, as JSON (None for
    references): two jobs of one key train one run."""

    suite: Suite
    folder: Path
    entries: tuple[str, ...]
    seed: int | None = None
    key: str | None = None

    @property
    def name(self) -> str:
        runs = "+".join(self.entries)
        return f"{self.suite.name}/{runs}" + ("" if self.seed is None else f" seed {self.seed}")

    @property
    def run_folder(self) -> Path | None:
        """The trained run's folder (benchmarks.records.run_dir); None for references."""
        return None if self.seed is None else self.folder / "runs" / self.entries[0] / f"seed{self.seed}"

    @property
    def log(self) -> Path:
        stem = "references" if self.seed is None else f"{self.entries[0]}-seed{self.seed}"
        return self.folder / LOGS / f"{stem}.log"


def suite_folder(out: Path, preset: str, suite: Suite) -> Path:
    """Where `--suite paper --out OUT` keeps a suite: OUT/PRESET-SUITE, as this repository's results/."""
    return out / f"{preset}-{suite.name}"


def plan_jobs(suites: Sequence[tuple[Suite, Path]], *, preset: str, seeds: int | None = None,
              first_seed: int = 0, steps: int | None = None, only: tuple[str, ...] = ()) -> list[Job]:  # fmt: skip
    """The jobs of `suites` (each with its folder) still to run, in order: per suite its reference predictors,
    then seed by seed (first_seed to `seeds` - 1, default the suite's) every trained entry (of `only` if given).
    A run with a record is left out."""
    from simdata.config import to_dict

    jobs = []
    for suite, folder in suites:
        chosen = [e for e in suite.entries if not only or e.name in only]
        references = tuple(e.name for e in chosen if not e.trained and not (run_dir(folder, e, None) / RECORD).exists())
        jobs += [Job(suite, folder, references)] if references else []
        for k in range(first_seed, seeds or suite.seeds):
            for e in chosen:
                if e.trained and not (run_dir(folder, e, k) / RECORD).exists():
                    key = json.dumps(to_dict(e.run_config(preset, k, steps or suite.steps)), sort_keys=True)
                    jobs.append(Job(suite, folder, (e.name,), k, key))
    return jobs


def job_argv(job: Job, *, preset: str, data: Path, device: str, steps: int | None, commit: bool,
             debug: bool = False) -> list[str]:  # fmt: skip
    """The child suite process of `job` (with `debug`, a failure in it logs its traceback)."""
    argv = [sys.executable, "-m", "benchmarks", "--suite", job.suite.name, "--preset", preset, "--out",
            str(job.folder), "--data", str(data), "--device", device, "--quiet", "--only", *job.entries]  # fmt: skip
    if job.seed is not None:
        argv += ["--seeds", str(job.seed + 1), "--first-seed", str(job.seed)]
    argv += ["--steps", str(steps)] if steps else []
    return argv + (["--commit"] if commit else []) + (["--debug"] if debug else [])


def child_env(workers: int) -> dict[str, str]:
    """The children's environment: the CPU's threads shared out among the workers, unless the caller set
    OMP_NUM_THREADS (two processes on one thread each beat one on two)."""
    env = dict(os.environ)
    env.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // workers)))
    return env


Launch = Callable[[Job], "subprocess.Popen[bytes]"]


def launcher(*, preset: str, data: Path, device: str, steps: int | None, commit: bool, workers: int,
             debug: bool = False) -> Launch:  # fmt: skip
    """Start a job's child in its own process group (so that stopping the schedule stops its `fiptr train` too),
    its output appended to job.log."""
    env = child_env(workers)

    def launch(job: Job) -> subprocess.Popen[bytes]:
        job.log.parent.mkdir(parents=True, exist_ok=True)
        log: IO[bytes] = open(job.log, "ab")
        try:
            argv = job_argv(job, preset=preset, data=data, device=device, steps=steps, commit=commit, debug=debug)
            return subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        finally:
            log.close()  # the child holds its own copy

    return launch


@dataclass(frozen=True)
class Outcome:
    """What run_jobs did: the jobs it started, those whose child failed, and those it left for later (they did
    not `fit`)."""

    ran: list[Job]
    failed: list[Job]
    left: list[Job]


def run_jobs(jobs: list[Job], launch: Launch, *, workers: int, fits: Callable[[Job], bool] | None = None,
             progress: bool = True, poll_s: float = 1.0) -> Outcome:  # fmt: skip
    """Run `jobs` with at most `workers` children at once, in order, except that a job waits while another job
    of its key runs (it then finds that run finished and reuses it), and a job that does not `fit` when its turn
    comes is left out (time only runs down, so it would not fit later either). After a failure no job starts;
    those running finish. An interrupt (Ctrl-C, SIGTERM) stops every child: each run resumes from its last
    checkpoint when the command is run again."""
    pending = list(jobs)
    running: list[tuple[Job, subprocess.Popen[bytes]]] = []
    ran: list[Job] = []
    failed: list[Job] = []
    left: list[Job] = []
    bar = tqdm(total=len(jobs), desc="bench schedule", unit="run", disable=not progress, dynamic_ncols=True)
    previous = {sig: signal.signal(sig, _raise_interrupt) for sig in STOP_SIGNALS}
    try:
        while pending or running:
            for job, child in [(j, c) for j, c in running if c.poll() is not None]:
                running.remove((job, child))
                bar.update()
                if child.returncode != 0:
                    failed.append(job)
                    tqdm.write(f"failed: {job.name} (exit code {child.returncode}); see {job.log}")
            while pending and not failed and len(running) < workers:
                busy = {j.key for j, _ in running if j.key is not None}
                ready = next((j for j in pending if j.key is None or j.key not in busy), None)
                if ready is None:
                    break
                pending.remove(ready)
                if fits is not None and not fits(ready):
                    left.append(ready)
                    bar.update()
                    continue
                running.append((ready, launch(ready)))
                ran.append(ready)
            if failed and not running:
                break
            bar.set_postfix_str(", ".join(j.name for j, _ in running))
            time.sleep(poll_s if running else 0)
    except KeyboardInterrupt:
        for sig in STOP_SIGNALS:  # a second Ctrl-C must not cut the stopping short
            signal.signal(sig, signal.SIG_IGN)
        stop_children([child for _, child in running])
        raise
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        bar.close()
    return Outcome(ran, failed, left)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def stop_children(children: list[subprocess.Popen[bytes]], grace_s: float = 30.0) -> None:
    """SIGTERM to every child's process group (its `fiptr train`, `fiptr eval` and loader workers with it), then
    SIGKILL to the groups still there after `grace_s` in all."""
    for child in children:
        _signal_group(child, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for child in children:
        try:
            child.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for child in children:
        _signal_group(child, signal.SIGKILL)  # the group's others too, where the child itself has gone
        child.wait()


def _signal_group(child: subprocess.Popen[bytes], sig: int) -> None:
    try:
        os.killpg(child.pid, sig)
    except ProcessLookupError:  # the whole group has gone
        pass


def under_way_elsewhere(jobs: list[Job], held: Callable[[Path], bool] | None = None) -> list[Job]:
    """The jobs whose run folder another process holds (`held`, default simdata.lock.lock_held: its `fiptr
    train` would refuse the folder and the schedule would stop there), and those of the same run (which would
    train it a second time beside it)."""
    from simdata.lock import lock_held

    held = held or lock_held
    keys = {j.key for j in jobs if j.run_folder is not None and held(j.run_folder)}
    return [j for j in jobs if j.key is not None and j.key in keys]


def check_suites(suites: Sequence[tuple[Suite, Path]], *, preset: str, seeds: int | None, first_seed: int,
                 steps: int | None, only: tuple[str, ...], digest: str | None) -> None:  # fmt: skip
    """What run_suite refuses, for every suite of the schedule before anything starts: unknown `only` entries, a
    first seed past the seeds, runs a suite would not train (`benchmarks.runner.refuse_stale_runs`; with
    `digest` None, before the dataset is there, all but those of another dataset)."""
    from benchmarks.runner import check_only, refuse_stale_runs

    for suite, folder in suites:
        check_only(suite, only)
        if first_seed >= (seeds or suite.seeds):
            raise ValueError(f"--first-seed {first_seed}: {suite.name} trains seeds 0 to {(seeds or suite.seeds) - 1}")
        entries = [e for e in suite.entries if not only or e.name in only]
        refuse_stale_runs(folder, entries, preset=preset, steps=steps or suite.steps, digest=digest)


def run_schedule(suites: Sequence[tuple[Suite, Path]], *, preset: str, data: Path, device: str = "cpu",
                 workers: int = 1, seeds: int | None = None, first_seed: int = 0, steps: int | None = None,
                 only: tuple[str, ...] = (), commit: bool = False, hours: float | None = None,
                 progress: bool = True, debug: bool = False) -> Outcome:  # fmt: skip
    """Every run of `suites` still to do, `workers` at a time (with `hours`, those that fit: see `fits_within`).
    Refuses at the start what `check_suites` refuses, and raises ChildFailed naming each failed job's log once the
    running ones are done. At the end each suite's reports and pictures are rebuilt once more (two children of one
    suite that finish together may each have written them from the records of a moment before), and committed
    with `commit`."""
    from benchmarks.git import git_commit
    from benchmarks.runner import run_suite
    from simdata.storage import dataset_digest, read_manifest

    digest = dataset_digest(read_manifest(data))
    check_suites(suites, preset=preset, seeds=seeds, first_seed=first_seed, steps=steps, only=only, digest=digest)
    jobs = plan_jobs(suites, preset=preset, seeds=seeds, first_seed=first_seed, steps=steps, only=only)
    elsewhere = under_way_elsewhere(jobs)
    if elsewhere:
        print(f"left out, under way in another process: {', '.join(j.name for j in elsewhere)}", file=sys.stderr)
        jobs = [j for j in jobs if j not in elsewhere]
    launch = launcher(preset=preset, data=data, device=device, steps=steps, commit=commit, workers=workers,
                      debug=debug)  # fmt: skip
    estimate = partial(job_seconds, preset=preset, steps=steps, device=device, digest=digest)
    fits = None if hours is None else fits_within(hours, estimate)
    outcome = run_jobs(jobs, launch, workers=workers, fits=fits, progress=progress)
    if outcome.failed:
        raise ChildFailed("; ".join(f"{j.name} failed: see {j.log}" for j in outcome.failed))
    for suite, folder in suites:
        if (folder / "runs").is_dir():
            on_record = partial(git_commit, folder) if commit else None
            run_suite(suite, preset=preset, out=folder, data=data, device=device, report_only=True,
                      progress=False, on_record=on_record)  # fmt: skip
    return outcome


def fits_within(hours: float, estimate: Callable[[Job], float | None],
                clock: Callable[[], float] = time.monotonic) -> Callable[[Job], bool]:  # fmt: skip
    """`run_jobs`'s `fits` for `--hours`: a job fits where `estimate` (seconds) ends it within `hours` of now
    (`clock`'s), the schedule's start; one of unknown pace is started (nothing says it will not fit)."""
    deadline = clock() + hours * 3600

    def fits(job: Job) -> bool:
        seconds = estimate(job)
        return seconds is None or clock() + seconds <= deadline

    return fits


def job_seconds(job: Job, *, preset: str, steps: int | None, device: str, digest: str | None) -> float | None:
    """The seconds `job` would take from now: its run's training left (`benchmarks.status`: from its checkpoint,
    at its own pace, else its entry's or its track's on this dataset and device; nothing for a run another job
    has finished meanwhile) and SCORING_S; None where the pace is unknown."""
    from benchmarks.status import seconds_left, suite_status

    if job.seed is None:
        return SCORING_S
    name, seed = job.entries[0], job.seed
    runs = suite_status(job.folder, job.suite, preset=preset, seeds=max(seed + 1, job.suite.seeds),
                        steps=steps or job.suite.steps, device=device, digest=digest)  # fmt: skip
    run = next(r for r in runs if r.entry.name == name and r.seed == seed)
    if run.state in ("to reuse", "reused", "finished"):
        return 0.0
    left = seconds_left(run)
    return None if left is None else left + SCORING_S
