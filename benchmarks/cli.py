"""`fiptr-bench` (also `python -m benchmarks`): run a benchmark suite (train, score, tables; resumable). Like
`fiptr`, any failure is one line and exit code 2 (`--debug` or FIPTR_DEBUG=1 shows the traceback)."""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

from benchmarks.schedule import PAPER, suite_folder
from benchmarks.suites import SPEED, SUITES, Suite
from fiptr.cli import reporting_failures
from fiptr.cli_args import ArgumentParser, device_name, fail, non_negative_int, positive_float, positive_int
from simdata.config import DATA_PRESETS

if TYPE_CHECKING:
    from benchmarks.status import RunStatus

PAPER_NAME = "paper"


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="fiptr-bench", description=__doc__)
    p.add_argument(
        "--suite",
        choices=sorted([*SUITES, PAPER_NAME]),
        default="main",
        help=f"{PAPER_NAME}: every suite of the paper's tables (main and the ablations), each in OUT/PRESET-SUITE",
    )
    p.add_argument("--preset", choices=sorted(DATA_PRESETS), default="small")
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="suite folder (with --suite paper, the folder of the suites' folders); a killed suite resumes there, "
        "and a run that a suite folder beside it finished with the same config is reused, not retrained",
    )
    p.add_argument("--data", type=Path, help="dataset folder (default: OUT/data, generated if absent)")
    p.add_argument("--seeds", type=positive_int, help="seeds per trained entry (default: the suite's)")
    p.add_argument(
        "--first-seed",
        type=non_negative_int,
        default=0,
        metavar="K",
        help="train seeds K to SEEDS - 1 only: a second suite process can take the later seeds of an entry",
    )
    p.add_argument("--steps", type=positive_int, help="training steps per run (default: the suite's or preset's)")
    p.add_argument("--device", type=device_name, default="cpu", help="cpu, cuda, cuda:1, ...")
    p.add_argument("--commit", action="store_true", help="git-commit records and reports as runs finish")
    p.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="train this many runs at once, each in its own process (of OMP_NUM_THREADS threads, default the "
        "CPU's threads shared out)",
    )
    p.add_argument(
        "--hours",
        type=positive_float,
        help="start only the runs whose estimated time (training left at the pace of the runs so far, and scoring) "
        "ends within this many hours; the others are left for a later command (for a machine lent for a while)",
    )
    p.add_argument("--only", nargs="+", default=(), metavar="ENTRY", help="run only these entries of the suite")
    nothing = p.add_mutually_exclusive_group()
    nothing.add_argument(
        "--report", action="store_true", help="run nothing: rebuild the reports from the finished runs (after --only)"
    )
    nothing.add_argument(
        "--status",
        action="store_true",
        help="run nothing: show where each run of the suite (its --seeds, --steps, --only) stands and the training "
        "time left",
    )
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--debug", action="store_true", help="show the traceback of a failure, not its one line")
    return p


def run(args: argparse.Namespace, parser: ArgumentParser) -> int:
    from benchmarks.git import git_commit
    from benchmarks.runner import run_suite
    from benchmarks.speed_suite import run_speed_suite
    from simdata.storage import DatasetError, read_manifest

    if args.data is not None:
        try:
            read_manifest(args.data)
        except DatasetError as e:
            fail(parser, f"--data: {e}")
    if args.hours is not None and (args.status or args.report):
        fail(parser, "--hours is for a command that trains; drop it with --status and --report")
    if args.suite == PAPER_NAME or args.hours is not None or (args.workers > 1 and not (args.status or args.report)):
        return run_scheduled(args, parser)
    suite = SUITES[args.suite]
    if args.status:
        print_status(suite, args, parser)
        return 0
    on_record = partial(git_commit, args.out) if args.commit else None
    common = {"preset": args.preset, "out": args.out, "data": args.data, "progress": not args.quiet,
              "report_only": args.report, "on_record": on_record}  # fmt: skip
    if suite is SPEED:
        records: list = run_speed_suite(**common)
    else:
        records = run_suite(suite, device=args.device, seeds=args.seeds, first_seed=args.first_seed,
                            steps=args.steps, only=tuple(args.only), **common)  # fmt: skip
    print((args.out / "RESULTS.md").read_text())
    print(f"{len(records)} runs; results in {args.out / 'results.json'}")
    return 0


def run_scheduled(args: argparse.Namespace, parser: ArgumentParser) -> int:
    """`--suite paper` (every suite of the paper's tables, in OUT/PRESET-SUITE) or `--workers N`: the runs as one
    schedule of child suite processes (benchmarks.schedule)."""
    from benchmarks.git import git_commit
    from benchmarks.runner import run_suite, suite_dataset
    from benchmarks.schedule import check_suites, run_schedule

    paper = args.suite == PAPER_NAME
    if paper and (args.only or args.first_seed):
        fail(parser, "--suite paper runs every entry and seed of each suite; --only and --first-seed are for one suite")
    if not paper and SUITES[args.suite] is SPEED:
        fail(parser, "--workers, --hours: the speed suite measures in one process at a time; drop --workers, --hours")
    suites = [(s, suite_folder(args.out, args.preset, s)) for s in PAPER] if paper else [(SUITES[args.suite], args.out)]
    if args.status or args.report:  # --suite paper: each suite that has started
        started = [(s, folder) for s, folder in suites if (folder / "runs").is_dir()]
        if not started:
            flag = "--status" if args.status else "--report"
            fail(parser, f"{flag}: no suite of the paper under {args.out} has runs")
        runs = []
        for suite, folder in started:
            if args.status:
                runs += print_status(suite, argparse.Namespace(**{**vars(args), "out": folder}), parser)
                print()
            else:
                on_record = partial(git_commit, folder) if args.commit else None
                run_suite(suite, preset=args.preset, out=folder, data=args.data, device=args.device, report_only=True,
                          progress=not args.quiet, on_record=on_record)  # fmt: skip
                print(f"rebuilt {folder / 'RESULTS.md'}")
        if args.status:
            print(schedule_summary(runs, started=len(started), suites=len(suites), workers=args.workers))
        return 0
    chosen = {"seeds": args.seeds, "first_seed": args.first_seed, "steps": args.steps, "only": tuple(args.only)}
    if args.data is None:  # what needs no dataset is refused before one is generated
        check_suites(suites, preset=args.preset, digest=None, **chosen)
    data = args.data or suite_dataset(args.out, None, args.preset, progress=not args.quiet, report_only=False)
    assert data is not None
    outcome = run_schedule(suites, preset=args.preset, data=data, device=args.device, workers=args.workers,
                           commit=args.commit, hours=args.hours, progress=not args.quiet, debug=args.debug,
                           **chosen)  # fmt: skip
    tables = ", ".join(str(folder / "RESULTS.md") for _, folder in suites)
    ran = len(outcome.ran)
    print(f"{ran} job{'s' * (ran != 1)} run; the tables: {tables}")
    if outcome.left:
        names = ", ".join(j.name for j in outcome.left)
        print(f"left for a later command (estimated to end past --hours {args.hours:g}): {names}")
    return 0


def schedule_summary(runs: list[RunStatus], *, started: int, suites: int, workers: int) -> str:
    """The last line of `--suite paper --status`: the training left over every suite, and per worker."""
    from benchmarks.status import duration, training_left, unknown_pace

    known, unknown = training_left(runs)
    line = f"The paper: {started} of {suites} suites started, {len(runs)} runs; {duration(known)} of training left"
    line += f" for one process, about {duration(known / workers)} with --workers {workers}" if workers > 1 else ""
    return line + unknown_pace(unknown) + "."


def print_status(suite: Suite, args: argparse.Namespace, parser: ArgumentParser) -> list[RunStatus]:
    from dataclasses import replace

    from benchmarks.records import require_runs
    from benchmarks.runner import check_only
    from benchmarks.status import status_report, suite_status
    from simdata.storage import dataset_digest, read_manifest

    if suite is SPEED:
        fail(parser, "--status: the speed suite measures, it trains nothing; --status is for the training suites")
    if args.first_seed:
        fail(parser, "--status shows every seed of the suite; drop --first-seed")
    require_runs(args.out, flag="--status")
    check_only(suite, tuple(args.only))
    if args.only:
        suite = replace(suite, entries=tuple(e for e in suite.entries if e.name in args.only))
    digest = dataset_digest(read_manifest(args.data)) if args.data is not None else None
    runs = suite_status(args.out, suite, preset=args.preset, seeds=args.seeds or suite.seeds,
                        steps=args.steps or suite.steps, device=args.device, digest=digest)  # fmt: skip
    print(f"{suite.name} in {args.out} (preset {args.preset}):\n")
    print(status_report(runs), end="")
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return reporting_failures(parser, lambda: run(args, parser), debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
