"""The README's and docs/results.md's suite tables, copied from the committed reports so that the pages cannot
drift from them.

Each region between a line `<!-- results: SUITE_DIR -->` and a line `<!-- /results -->` is replaced by the table of
results/SUITE_DIR/RESULTS.md: its first run of lines that start with `|`, and its "Not retrained..." note if it has
one. A region may name any other report under results/ instead: `<!-- results: small-claims/ABLATIONS.md -->`.
Everything outside the regions stays as it is, byte for byte.

    python -m benchmarks.results_doc            # rewrite the stale regions of both pages
    python -m benchmarks.results_doc --check    # write nothing; exit 1 naming the stale regions (the tests run this)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from simdata.storage import write_text_atomic


def doc_for(results_root: Path) -> Path:
    """The results page of the tree whose suites lie in `results_root` (ROOT/results -> ROOT/docs/results.md)."""
    return results_root.parent / "docs" / "results.md"


def pages_for(results_root: Path) -> list[Path]:
    """The pages with regions of that tree: its README (the main table) and its results page."""
    return [results_root.parent / "README.md", doc_for(results_root)]


RESULTS = Path(__file__).resolve().parents[1] / "results"
DOC = doc_for(RESULTS)
README = RESULTS.parent / "README.md"
BEGIN, END = "<!-- results: ", "<!-- /results -->"
NOTE = "Not retrained"


def table_of(report: str) -> list[str]:
    """The region's lines for one report: a blank line, the table, the note (after a blank line), a blank line."""
    lines = report.splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith("|")), None)
    if start is None:
        raise ValueError("no table (no line starts with '|')")
    end = start
    while end < len(lines) and lines[end].startswith("|"):
        end += 1
    notes = [line for line in lines[end:] if line.startswith(NOTE)][:1]
    return ["", *lines[start:end], *[part for note in notes for part in ("", note)], ""]


def region_of(line: str) -> str | None:
    """The suite folder a region's first marker line names; None for any other line."""
    line = line.strip()
    return line[len(BEGIN) : -len("-->")].strip() if line.startswith(BEGIN) and line.endswith("-->") else None


def render(doc: str, results_root: Path) -> tuple[str, list[str]]:
    """The doc with every region rewritten from `results_root`, and the suite folders whose region changed."""
    lines = doc.splitlines(keepends=True)
    out: list[str] = []
    stale: list[str] = []
    i = 0
    while i < len(lines):
        out.append(lines[i])
        suite = region_of(lines[i])
        i += 1
        if suite is None:
            continue
        end = next(
            (j for j in range(i, len(lines)) if lines[j].strip() == END or region_of(lines[j]) is not None), len(lines)
        )
        if end == len(lines) or lines[end].strip() != END:
            raise ValueError(f"the region of {suite} has no {END} line before the next region or the end")
        report = results_root / suite if suite.endswith(".md") else results_root / suite / "RESULTS.md"
        if not report.resolve().is_relative_to(results_root.resolve()):
            raise ValueError(f"the region of {suite} names a report outside {results_root}")
        try:
            table = table_of(report.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{report}: {e}") from e
        fresh = [line + "\n" for line in table]
        if lines[i:end] != fresh:
            stale.append(suite)
        out.extend(fresh)
        i = end
    return "".join(out), stale


def update(doc_path: Path = DOC, results_root: Path = RESULTS, *, check: bool = False) -> list[str]:
    """Rewrite the stale regions of `doc_path` (atomically; not with `check`); return their suite folders."""
    text, stale = render(doc_path.read_text(), results_root)
    if stale and not check:
        write_text_atomic(doc_path, text)
    return stale


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.results_doc",
        description="Copy the suites' tables into the README and docs/results.md.",
    )
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if a region is stale")
    p.add_argument("--doc", type=Path, action="append",
                   help="a page to update (repeatable; default: README.md and docs/results.md)")  # fmt: skip
    p.add_argument("--results", type=Path, default=RESULTS, help="the suites' folder (default: results/)")
    args = p.parse_args(argv)
    stale_any = False
    for doc in args.doc or pages_for(args.results):
        try:
            stale = update(doc, args.results, check=args.check)
        except (OSError, ValueError) as e:
            p.exit(2, f"{p.prog}: error: {doc}: {e}\n")
        for suite in stale:
            verb = "is stale" if args.check else "rewritten"
            print(f"{doc}: the region of {suite} {verb}", file=sys.stderr if args.check else sys.stdout)
        stale_any = stale_any or bool(stale)
    return 1 if args.check and stale_any else 0


if __name__ == "__main__":
    sys.exit(main())
