"""Welch's verdict on two entries' seeds, and reading an entry's records and budget: what the claims report
(benchmarks.claims) and the ablations' table (benchmarks.ablation_table) both judge with."""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass
from pathlib import Path

from benchmarks.records import RunRecord, load_record, record_paths
from benchmarks.suites import Entry, Suite

ALPHA = 0.05
MARKS = {"held": "↑", "did not hold": "↓", "not separable from noise": "", "one seed": "?"}


@dataclass(frozen=True)
class Difference:
    """One metric of a claim: the difference of the means (points), each side's spread, the verdict, the 95 %
    interval it tests (None with one seed), and the paper's difference where it has both rows."""

    metric: str
    value: float
    spreads: tuple[str, str]
    verdict: str
    interval: tuple[float, float] | None
    paper: float | None


def verdict(better: list[float], worse: list[float], exact: tuple[bool, bool] = (False, False)) -> str:
    """'held', 'did not hold', 'not separable from noise', or 'one seed' where a side has fewer than two values.
    exact: whether each side is a single score without noise (a reference predictor's); the other is tested
    against it."""
    from scipy.stats import ttest_1samp, ttest_ind

    sides = (better, worse)
    if not all(math.isfinite(x) for v in sides for x in v):
        raise ValueError(f"a verdict on a score that is not a number: {better} against {worse}")
    if any(len(v) < 2 and not e for v, e in zip(sides, exact)):
        return "one seed"
    diff = statistics.fmean(better) - statistics.fmean(worse)
    variances = [0.0 if e else statistics.variance(v) for v, e in zip(sides, exact)]
    if variances[0] == variances[1] == 0.0:
        p = 0.0 if diff != 0 else 1.0  # no spread at all: any difference is exact
    elif any(exact):
        sample, fixed = (worse, better) if exact[0] else (better, worse)
        p = float(ttest_1samp(sample, statistics.fmean(fixed)).pvalue)
    else:
        p = float(ttest_ind(better, worse, equal_var=False).pvalue)
    if p >= ALPHA:
        return "not separable from noise"
    return "held" if diff > 0 else "did not hold"


def interval(better: list[float], worse: list[float], exact: tuple[bool, bool] = (False, False),
             level: float = 1 - ALPHA) -> tuple[float, float] | None:  # fmt: skip
    """The `level` confidence interval of mean(better) - mean(worse) that `verdict` tests, so that it leaves out 0
    exactly where the verdict is held or did not hold: Welch's (Welch-Satterthwaite degrees of freedom), or where
    a side is exact the one-sample t interval of the other; None where a side has a single seed."""
    from scipy.stats import t

    sides = (better, worse)
    if any(len(v) < 2 and not e for v, e in zip(sides, exact)):
        return None
    diff = statistics.fmean(better) - statistics.fmean(worse)
    terms = [0.0 if e else statistics.variance(v) / len(v) for v, e in zip(sides, exact)]  # squared standard errors
    se2 = sum(terms)
    if se2 == 0.0:
        return diff, diff
    df = se2**2 / sum(term**2 / (len(v) - 1) for term, v, e in zip(terms, sides, exact) if not e)
    half = float(t.ppf(0.5 + level / 2, df)) * se2**0.5
    return diff - half, diff + half


def suite_entry(suite: Suite, name: str) -> Entry:
    match = [e for e in suite.entries if e.name == name]
    if not match:
        raise ValueError(f"suite {suite.name} has no entry {name!r}")
    return match[0]


def entry_records(results: Path, preset: str, suite: Suite, entry: str) -> list[RunRecord]:
    return [load_record(p) for p in record_paths(results / f"{preset}-{suite.name}", suite_entry(suite, entry))]


def spread(values: list[float]) -> str:
    return f"{statistics.stdev(values):.1f}" if len(values) > 1 else "–"


def is_reference(records: list[RunRecord]) -> bool:
    """A reference predictor's records (static, constant velocity): one exact score, no seeds, no budget."""
    return bool(records[0].get("reference"))


def budget(records: list[RunRecord]) -> str:
    """Training steps and model revision (a record without one predates revision 2), e.g. '1,000 (rev. 1)'; '–'
    for a reference predictor."""
    if is_reference(records):
        return "–"
    found = sorted({(r["config"]["train"]["steps"], r.get("model_revision", 1)) for r in records if "config" in r})
    return " / ".join(f"{steps:,} (rev. {rev})" for steps, rev in found) or "?"
