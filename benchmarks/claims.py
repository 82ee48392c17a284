"""The paper's claims, each judged from the suites' committed records: per metric the difference of the means
(the entry the paper says is better minus the other), the seed spread of each, and a verdict: held, did not hold
(the other entry is ahead), or not separable from noise (Welch's two-sided t-test over seeds at 5 %); with one
seed on either side no verdict is given. A reference predictor (static, constant velocity) has no seeds: its one
score is exact, and the other side is tested against it (a one-sample t-test). Beside the paper's claims, the
questions this benchmark asks beyond it (BEYOND).

    python -m benchmarks.claims --preset small            # writes results/small-claims/RESULTS.md, ABLATIONS.md
    python -m benchmarks.claims --preset small --check    # writes nothing; exit 1 if either file is stale
"""

from __future__ import annotations

import argparse
import hashlib
import json
import statistics
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from benchmarks.records import METRIC_TITLES, RunRecord
from benchmarks.reports import table_values
from benchmarks.scenarios import samples_of, scenario_order, scenario_scores
from benchmarks.suites import BRANCHES, ENCODERS, MAIN, MATCHING, PREDICTOR, SHARED, Suite
from benchmarks.verdicts import (
    ALPHA,
    MARKS,
    Difference,
    budget,
    entry_records,
    interval,
    is_reference,
    spread,
    suite_entry,
    verdict,
)
from simdata.storage import write_text_atomic

VPQ = ("vpq_near", "vpq_far")
FIGURE_VERSION = 1  # raise it with a change to what benchmarks.figures.claims_figure draws: the reports go stale


@dataclass(frozen=True)
class Claim:
    """`better` beats `worse` on `metrics` (keys of METRIC_TITLES), both entries of `suite`."""

    text: str
    suite: Suite
    better: str
    worse: str
    metrics: tuple[str, ...] = VPQ


CLAIMS = (
    Claim("End-to-end FipTR beats the dense pipeline (Table 1), oracle-bev", MAIN, "fiptr-oracle-bev",
          "dense-oracle-bev"),
    Claim("End-to-end FipTR beats the dense pipeline (Table 1), cameras", MAIN, "fiptr-cameras", "dense-cameras"),
    Claim("FADA beats vanilla deformable attention (Table 2)", PREDICTOR, "fada", "deformable-attention"),
    Claim("FADA beats the RNN predictor (Table 2)", PREDICTOR, "fada", "rnn"),
    Claim("FADA beats the CNN predictor (Table 2)", PREDICTOR, "fada", "cnn"),
    Claim("FADA beats vanilla deformable attention with LSS (Table 3)", ENCODERS, "bevdet4d-fada", "bevdet4d-da"),
    Claim("FADA beats vanilla deformable attention with BEVFormer (Table 3)", ENCODERS, "bevformer-fada",
          "bevformer-da"),
    Claim("Per-frame mask heads beat shared ones (Table 4)", SHARED, "none-shared", "shared-mask-heads"),
    Claim("Per-frame flow CNNs beat a shared one (Table 4)", SHARED, "none-shared", "shared-flow-cnn"),
    Claim("Multi-frame mask matching beats single-frame (Table 5)", MATCHING, "multi-frame-mask",
          "single-frame-mask"),
    Claim("Multi-frame mask matching beats box-only (Table 5)", MATCHING, "multi-frame-mask", "box-only"),
    Claim("The masks need the box branch (Table 6)", BRANCHES, "box-and-mask-branch", "without-box-branch",
          ("iou_near", "vpq_far")),
)  # fmt: skip
# Not the paper's: two-stage query selection (fiptr.model.query_selection), and whether a learned predictor given
# perfect perception of the past reaches constant-velocity extrapolation (the simulator's cars mostly keep theirs).
BEYOND = (
    Claim("Two-stage query selection beats learned queries, oracle-bev", MAIN, "fiptr-oracle-bev-query-selection",
          "fiptr-oracle-bev"),
    Claim("Two-stage query selection beats learned queries, cameras", MAIN, "fiptr-cameras-query-selection",
          "fiptr-cameras"),
    Claim("FipTR with perfect perception beats constant velocity", MAIN, "fiptr-oracle-bev", "constant-velocity"),
    Claim("FipTR with query selection and perfect perception beats constant velocity", MAIN,
          "fiptr-oracle-bev-query-selection", "constant-velocity"),
    Claim("The dense baseline with perfect perception beats constant velocity", MAIN, "dense-oracle-bev",
          "constant-velocity"),
    # constant velocity knows each car's true velocity; occupancy-velocity measures it on the models' own input
    Claim("FipTR with perfect perception beats constant velocity measured on its input", MAIN, "fiptr-oracle-bev",
          "occupancy-velocity"),
    Claim("FipTR with query selection beats constant velocity measured on its input", MAIN,
          "fiptr-oracle-bev-query-selection", "occupancy-velocity"),
    Claim("The dense baseline beats constant velocity measured on its input", MAIN, "dense-oracle-bev",
          "occupancy-velocity"),
)  # fmt: skip


# the learned entries given the true past, compared scenario by scenario with each constant-velocity extrapolation
LEARNED_ORACLE_BEV = ("fiptr-oracle-bev", "fiptr-oracle-bev-query-selection", "dense-oracle-bev")
EXTRAPOLATIONS = {
    "constant-velocity": "constant velocity's (true velocities)",
    "occupancy-velocity": "occupancy-velocity's (velocities measured on the past occupancy)",
}


def claim_differences(claim: Claim, a: list[RunRecord], b: list[RunRecord]) -> list[Difference]:
    """Per metric of `claim`, `a` (the records of claim.better) against `b` (claim.worse's)."""
    values_a, values_b = [table_values(r) for r in a], [table_values(r) for r in b]
    exact = (is_reference(a), is_reference(b))
    papers = [suite_entry(claim.suite, name).paper for name in (claim.better, claim.worse)]
    found = []
    for key in claim.metrics:
        va, vb = [v[key] for v in values_a], [v[key] for v in values_b]
        paper = papers[0][key] - papers[1][key] if all(key in p for p in papers) else None
        found.append(Difference(key, statistics.fmean(va) - statistics.fmean(vb), (spread(va), spread(vb)),
                                verdict(va, vb, exact), interval(va, vb, exact), paper))  # fmt: skip
    return found


def claim_row(claim: Claim, results: Path, preset: str) -> str:
    """The claim's table row: per metric 'difference (spread better / worse): verdict'."""
    a, b = (entry_records(results, preset, claim.suite, e) for e in (claim.better, claim.worse))
    if not a or not b:
        missing = " and ".join(e for e, r in ((claim.better, a), (claim.worse, b)) if not r)
        return f"| {claim.text} | `{claim.better}` vs `{claim.worse}` | – | – | not run ({missing}) |"
    cells = [f"{METRIC_TITLES[d.metric]} {d.value:+.1f} (± {d.spreads[0]} / {d.spreads[1]}): {d.verdict}"
             for d in claim_differences(claim, a, b)]  # fmt: skip
    digests = {r.get("data_digest") for r in a + b}
    budget_a, budget_b = budget(a), budget(b)
    # a reference predictor has no budget ("–"): the row gives the trained side's
    shown = budget_a if budget_b in (budget_a, "–") else budget_b if budget_a == "–" else f"{budget_a} vs {budget_b}"
    note = "; datasets differ" if len(digests) > 1 else ""
    return (f"| {claim.text} | `{claim.better}` vs `{claim.worse}` | {len(a)} / {len(b)} | {shown}{note} | "
            f"{'<br>'.join(cells)} |")  # fmt: skip


def scenario_table(results: Path, preset: str, against: str = "constant-velocity") -> list[str]:
    """Per learned entry of LEARNED_ORACLE_BEV and scenario of the test split: its VPQ near / far minus
    those of reference `against` (a key of EXTRAPOLATIONS), each marked by the one-sample verdict (MARKS). Empty
    until `against` is scored."""
    names = [against, *LEARNED_ORACLE_BEV]
    scores = scenario_scores([r for name in names for r in entry_records(results, preset, MAIN, name)])
    fixed = scores.pop(against, {})
    reference = {against: fixed}
    scenarios = scenario_order(reference)
    if not scenarios or not scores:
        return []
    samples = samples_of(reference)
    lines = [f"| VPQ near / far minus {against} | " + " | ".join(f"{s} ({samples[s]})" for s in scenarios)
             + " |", "|---" * (len(scenarios) + 1) + "|"]  # fmt: skip
    for name in LEARNED_ORACLE_BEV:
        if name not in scores:
            continue
        cells = []
        for s in scenarios:
            by_metric = scores[name].get(s)
            if by_metric is None:
                cells.append("– / –")
                continue
            exact = [fixed[s][key][0] for key in VPQ]
            cells.append(" / ".join(
                f"{statistics.fmean(by_metric[key]) - ref:+.1f}"
                f"{MARKS[verdict(by_metric[key], [ref], exact=(False, True))]}"
                for key, ref in zip(VPQ, exact)))  # fmt: skip
        seeds = len(next(iter(scores[name].values()))["samples"])
        lines.append(f"| `{name}` ({seeds} seed{'s' * (seeds > 1)}) | " + " | ".join(cells) + " |")
    return lines


def claims_report(results: Path, preset: str) -> str:
    head = [f"# The paper's claims on `{preset}`", "",
            "From the suites' records (`python -m benchmarks.claims`): per metric, the first entry's mean minus the "
            "second's in points, the seed spread (sample std) of each in brackets, and the verdict of Welch's "
            f"two-sided t-test over seeds at {ALPHA:.0%} (held: the first is ahead; did not hold: the second is).",
            *picture_link(results, preset), "",
            "| claim | entries | seeds | training steps (model revision) | difference (spread): verdict |",
            "|---|---|---|---|---|"]  # fmt: skip
    beyond = ["", "## Beyond the paper", "",
              "A reference predictor's score is exact (no seeds): the other side's seeds are tested against it.", "",
              *head[-2:]]  # fmt: skip
    rows = [claim_row(c, results, preset) for c in CLAIMS]
    lines = head + rows + beyond + [claim_row(c, results, preset) for c in BEYOND]
    for against, whose in EXTRAPOLATIONS.items():
        scenarios = scenario_table(results, preset, against)
        if scenarios:
            lines += ["", f"By scenario of the test split (samples in brackets): the mean over seeds minus {whose}, "
                      f"↑ ahead of it and ↓ behind it at {ALPHA:.0%} (a one-sample t-test over seeds), unmarked not "
                      "separable from noise, ? one seed.", "", *scenarios]  # fmt: skip
    return "\n".join(lines) + "\n"


def picture_link(results: Path, preset: str) -> list[str]:
    """The report's lines that show the picture, with the digest of what it draws, so that the report (which
    `--check` and the tests compare) is stale whenever the picture is; none before a claim has run."""
    rows, beyond = figure_rows(results, preset)
    if not rows:
        return []
    return ["", f"![each claim's difference, with the {1 - ALPHA:.0%} interval its verdict tests, beside the paper's]"
                f"(claims.png) <!-- picture of {figure_digest(rows, beyond)} -->"]  # fmt: skip


def figure_digest(rows: list[tuple[str, list[Difference]]], beyond: int) -> str:
    data = [FIGURE_VERSION, beyond, [[label, [asdict(d) for d in ds]] for label, ds in rows]]
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:12]


def claims_path(results: Path, preset: str) -> Path:
    return results / f"{preset}-claims" / "RESULTS.md"


def figure_stem(results: Path, preset: str) -> Path:
    return results / f"{preset}-claims" / "claims"


def figure_paths(results: Path, preset: str) -> list[Path]:
    """The claims picture's files, PNG and SVG (benchmarks.figures.save)."""
    return [figure_stem(results, preset).with_suffix(suffix) for suffix in (".png", ".svg")]


def figure_rows(results: Path, preset: str) -> tuple[list[tuple[str, list[Difference]]], int]:
    """The claims picture's rows, every claim that has run (the paper's, then those beyond it), each its label and
    differences (a claim of other metrics than VPQ near and far names them; "(rev. 1)" after the label of one with
    a run of model revision 1), and the number of the paper's."""
    rows: list[tuple[str, list[Difference]]] = []
    for claims in (CLAIMS, BEYOND):
        beyond = len(rows)  # the rows before BEYOND's
        for c in claims:
            a, b = (entry_records(results, preset, c.suite, e) for e in (c.better, c.worse))
            if len(c.metrics) != len(VPQ):
                raise ValueError(f"claim {c.text!r}: the picture has a panel for each of two metrics, not {c.metrics}")
            if a and b:
                other = [f"{side}: {METRIC_TITLES[key]}" for side, key, usual in zip(("left", "right"), c.metrics, VPQ)
                         if key != usual]  # fmt: skip
                label = c.text + (f" [{', '.join(other)}]" if other else "")
                label += " (rev. 1)" if any(r.get("model_revision", 1) == 1 for r in a + b if "config" in r) else ""
                rows.append((label, claim_differences(c, a, b)))
    return rows, beyond


def write_claims_figure(rows: list[tuple[str, list[Difference]]], beyond: int, stem: Path) -> list[Path]:
    """stem.png and .svg: benchmarks.figures.claims_figure of `figure_rows`' rows; [] before any claim has run."""
    from benchmarks.figures import claims_figure, save

    if not rows:
        return []
    titles = (METRIC_TITLES[VPQ[0]], METRIC_TITLES[VPQ[1]])
    return save(claims_figure(rows, titles, beyond), stem)


def write_claims(results: Path, preset: str, *, check: bool = False) -> bool:
    """Rewrite the claims report and the ablations' table beside it (benchmarks.ablation_table) where stale; with
    `check`, write nothing. True if either was (or is) stale."""
    from benchmarks.ablation_table import ablation_report, ablations_path

    stale = False
    for path, text in ((claims_path(results, preset), claims_report(results, preset)),
                       (ablations_path(results, preset), ablation_report(results, preset))):  # fmt: skip
        if path.is_file() and path.read_text() == text:
            continue
        stale = True
        if not check:
            path.parent.mkdir(parents=True, exist_ok=True)
            write_text_atomic(path, text)
    pictures = figure_paths(results, preset)
    rows, beyond = figure_rows(results, preset)
    redraw = stale or any(p.exists() != bool(rows) for p in pictures)  # the report's digest covers what they show
    if redraw and not check:
        for p in pictures:
            p.unlink(missing_ok=True)  # none is left behind that the report no longer shows
        try:
            write_claims_figure(rows, beyond, figure_stem(results, preset))
        except Exception as e:  # a picture must not stop a suite's commit of its records
            print(f"benchmarks.claims: warning: {pictures[0]} not drawn: {type(e).__name__}: {e}", file=sys.stderr)
    return redraw


def main(argv: list[str] | None = None) -> int:
    from benchmarks.results_doc import RESULTS
    from simdata.config import DATA_PRESETS

    p = argparse.ArgumentParser(prog="python -m benchmarks.claims", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--preset", choices=sorted(DATA_PRESETS), default="small")
    p.add_argument("--results", type=Path, default=RESULTS, help="the folder of the suite folders")
    p.add_argument("--check", action="store_true")
    args = p.parse_args(argv)
    stale = write_claims(args.results, args.preset, check=args.check)
    if args.check and stale:
        print(f"{claims_path(args.results, args.preset).parent} is stale: run python -m benchmarks.claims --preset "
              f"{args.preset}", file=sys.stderr)  # fmt: skip
        return 1
    print(claims_path(args.results, args.preset).read_text() if not args.check else "up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
