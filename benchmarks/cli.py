"""`fiptr-bench` (also `python -m benchmarks`): run a benchmark suite (train, score, tables; resumable). Like
`fiptr`, any failure is one line and exit code 2 (`--debug` or FIPTR_DEBUG=1 shows the traceback)."""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

from benchmarks.suites import SPEED, SUITES
from fiptr.cli import reporting_failures
from fiptr.cli_args import ArgumentParser, device_name, fail, non_negative_int, positive_int
from simdata.config import DATA_PRESETS


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog="fiptr-bench", description=__doc__)
    p.add_argument("--suite", choices=sorted(SUITES), default="main")
    p.add_argument("--preset", choices=sorted(DATA_PRESETS), default="small")
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="suite folder; a killed suite resumes there, and a run that a suite folder beside it "
        "finished with the same config is reused, not retrained",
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
    p.add_argument("--only", nargs="+", default=(), metavar="ENTRY", help="run only these entries of the suite")
    p.add_argument(
        "--report", action="store_true", help="run nothing: rebuild the reports from the finished runs (after --only)"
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
    on_record = partial(git_commit, args.out) if args.commit else None
    suite = SUITES[args.suite]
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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return reporting_failures(parser, lambda: run(args, parser), debug=args.debug)


if __name__ == "__main__":
    sys.exit(main())
