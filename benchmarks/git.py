"""`fiptr-bench --commit`: a suite's records, finished runs' curves and reports committed to git as they come, so
that a suite can span sessions and machines. A step after each record, not part of running the suite."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from benchmarks.records import RECORD
from benchmarks.runner import RUN_CONFIG
from fiptr.errors import ChildFailed
from fiptr.metrics_log import METRICS


def git_commit(out: Path, message: str) -> None:
    """Commit the suite's records and reports (not its checkpoints or data); a no-op outside a git work tree."""
    inside = subprocess.run(["git", "-C", str(out), "rev-parse", "--is-inside-work-tree"], capture_output=True)
    if inside.returncode != 0:
        return
    records = list(out.glob(f"runs/**/{RECORD}"))
    # finished runs' curves (not a running one's) and the run configs their records' commands name
    curves = [record.parent / name for record in records for name in (METRICS, RUN_CONFIG)]
    found = [out / "results.json", out / "RESULTS.md", *out.glob("*.png"), *out.glob("*.svg"), *records, *curves]
    found += refresh_results_page(out)
    paths = [os.path.relpath(p, out) for p in found if p.exists()]
    if not paths:
        return
    git(out, "add", "-f", "--", *paths)
    if git(out, "diff", "--cached", "--quiet", "--", *paths, check=False).returncode == 0:
        return  # nothing new
    done = git(out, "commit", "-q", "-m", message, "--", *paths, check=False)
    if done.returncode != 0:
        print(f"fiptr-bench: warning: git commit in {out} failed: {done.stderr.strip()}", file=sys.stderr)


def refresh_results_page(out: Path) -> list[Path]:
    """Where the suite folder is ROOT/results/PRESET-SUITE of a tree with ROOT/docs/results.md, the preset's
    claims report and ablations' table (benchmarks.claims) and the regions of that page and of ROOT/README.md
    rewritten from the reports (benchmarks.results_doc), so a suite's commit never leaves them, which the tests
    hold to the records, stale; [] elsewhere, or with a warning where a page cannot be rendered."""
    from benchmarks.ablation_table import ablations_path
    from benchmarks.claims import claims_path, figure_paths, write_claims
    from benchmarks.results_doc import doc_for, pages_for, update
    from simdata.config import DATA_PRESETS

    results = out.resolve().parent
    if results.name != "results" or not doc_for(results).is_file():
        return []
    pages = [page for page in pages_for(results) if page.is_file()]
    preset = out.resolve().name.split("-")[0]
    claims = [claims_path(results, preset), ablations_path(results, preset)] if preset in DATA_PRESETS else []
    try:
        if claims:
            write_claims(results, preset)
        for page in pages:
            update(page, results)
    except ValueError as e:
        print(f"fiptr-bench: warning: {' and '.join(map(str, pages))} not updated: {e}", file=sys.stderr)
        return []
    figures = figure_paths(results, preset) if claims else []
    return [*claims, *[f for f in figures if f.is_file()], *pages]


def git(where: Path, *args: str, check: bool = True, attempts: int = 30) -> subprocess.CompletedProcess[str]:
    """Run git, waiting out another process's index.lock (two suites committing into one work tree)."""
    for _ in range(max(attempts, 1)):
        done = subprocess.run(["git", "-C", str(where), *args], capture_output=True, text=True)
        if "index.lock" not in done.stderr:
            break
        time.sleep(2)
    if check and done.returncode != 0:
        raise ChildFailed(f"git {' '.join(args)} in {where} failed: {done.stderr.strip()}")
    return done
