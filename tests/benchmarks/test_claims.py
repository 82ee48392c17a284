"""The claims report: verdicts of Welch's t-test on hand-worked cases, rows built from a suite's records, and the
committed report up to date with the committed records."""

import json
from pathlib import Path

import numpy as np
import pytest

import benchmarks.claims as claims
from benchmarks.claims import BEYOND, CLAIMS, claims_path, claims_report, main, verdict, write_claims
from benchmarks.results_doc import RESULTS
from benchmarks.verdicts import interval
from tests.helpers import write_run_record


def test_verdicts_of_hand_worked_cases():
    # means 11 and 6, variances 1 and 1: t = 5 / sqrt(1/3 + 1/3) = 6.12 on 4 degrees of freedom, p = 0.0036
    assert verdict([10, 11, 12], [5, 6, 7]) == "held"
    assert verdict([5, 6, 7], [10, 11, 12]) == "did not hold"
    # means 12 and 11, variances 4 and 4: t = 1 / sqrt(4/3 + 4/3) = 0.61, p = 0.57
    assert verdict([10, 12, 14], [9, 11, 13]) == "not separable from noise"
    assert verdict([20.0], [1.0, 2.0]) == "one seed"
    assert verdict([2.0, 2.0], [1.0, 1.0]) == "held"  # no spread: the difference is exact
    assert verdict([1.0, 1.0], [1.0, 1.0]) == "not separable from noise"


def test_a_reference_predictors_exact_score_is_tested_by_a_one_sample_t_test():
    # mean 11, std 1 over 3 seeds: against 8, t = 3 / (1 / sqrt(3)) = 5.20 on 2 degrees of freedom, p = 0.035;
    # against 10, t = 1.73, p = 0.23. Welch's test would need two values on the reference's side.
    assert verdict([10, 11, 12], [8.0], exact=(False, True)) == "held"
    assert verdict([8.0], [10, 11, 12], exact=(True, False)) == "did not hold"
    assert verdict([10, 11, 12], [10.0], exact=(False, True)) == "not separable from noise"
    assert verdict([11.0], [8.0], exact=(False, True)) == "one seed"  # the trained side has one seed
    assert verdict([11.0], [8.0], exact=(True, True)) == "held"  # two references: an exact difference
    assert verdict([9.0, 9.0], [8.0], exact=(False, True)) == "held"  # no spread on either side


def test_the_t_test_is_welchs_not_the_pooled_one():
    # a: mean 10, variance 0.01 (n 2); b: mean 0, variance 50 (n 8). Welch: se = sqrt(0.005 + 6.25) = 2.50,
    # t = 4.0 on ~7.0 degrees of freedom, p = 0.005; pooled: s^2 = (0.01 + 7 * 50) / 8 = 43.75,
    # se = sqrt(43.75 * (1/2 + 1/8)) = 5.23, t = 1.91 on 8 degrees of freedom, p = 0.09
    a = [9.929289321881345, 10.070710678118655]
    b = [-10.0, 10.0, 0.0, 0.0, 5.0, -5.0, 5.0, -5.0]
    b = [v * (50 / (sum(x * x for x in b) / 7)) ** 0.5 for v in b]  # variance exactly 50
    assert verdict(a, b) == "held"


def test_the_interval_is_the_one_the_verdict_tests():
    # means 11 and 6, variances 1 and 1: se = sqrt(1/3 + 1/3) = 0.8165 on 4 degrees of freedom, t(0.975) = 2.7764
    assert interval([10, 11, 12], [5, 6, 7]) == pytest.approx((5 - 2.2669, 5 + 2.2669), abs=1e-4)
    # against an exact 8: se = 1 / sqrt(3) on 2 degrees of freedom, t(0.975) = 4.3027
    assert interval([10, 11, 12], [8.0], exact=(False, True)) == pytest.approx((3 - 2.4841, 3 + 2.4841), abs=1e-4)
    assert interval([8.0], [10, 11, 12], exact=(True, False)) == pytest.approx((-3 - 2.4841, -3 + 2.4841), abs=1e-4)
    assert interval([20.0], [1.0, 2.0]) is None and interval([2.0, 2.0], [1.0, 1.0]) == (1.0, 1.0)
    from scipy.stats import ttest_ind

    a, b = [9.93, 10.07], [-10.0, 10.0, 0.0, 0.0, 5.0, -5.0, 5.0, -5.0]  # Welch's degrees of freedom, ~7
    assert interval(a, b) == pytest.approx(tuple(ttest_ind(a, b, equal_var=False).confidence_interval(0.95)))
    Pair = tuple[list[float], list[float]]
    cases: list[Pair] = [([10, 11, 12], [5, 6, 7]), ([10, 12, 14], [9, 11, 13]), ([5, 6, 7], [10, 11, 12]), (a, b),
                         ([1.0, 1.2, 0.9], [0.2, 0.9, 0.4]), ([1.0, 1.2, 0.9], [0.1, 0.3, 0.2, 0.4])]  # fmt: skip
    exact_cases: list[Pair] = [([10, 11, 12], [8.0]), ([10, 11, 12], [10.0]), ([9.0, 9.0], [8.0]), ([8.0, 8.0], [8.0])]
    checks: list[tuple[list[float], list[float], tuple[bool, bool]]] = [(x, y, (False, False)) for x, y in cases]
    checks += [(x, y, (False, True)) for x, y in exact_cases] + [(y, x, (True, False)) for x, y in exact_cases]
    for better, worse, exact in checks:
        found = interval(better, worse, exact)
        assert found is not None
        low, high = found
        assert verdict(better, worse, exact) == ("held" if low > 0 else "did not hold" if high < 0 else
                                                 "not separable from noise")  # fmt: skip
    with pytest.raises(ValueError, match="not a number"):
        verdict([1.0, float("nan")], [1.0, 2.0])


def test_the_claims_picture_has_a_row_per_claim_that_ran_with_its_interval_and_the_papers_difference(tmp_path):
    from matplotlib.colors import to_rgba

    from benchmarks.figures import VERDICT_COLOURS, claims_figure

    for seed, (fada, vanilla) in enumerate([(0.30, 0.20), (0.31, 0.21), (0.32, 0.22)]):
        write_record(tmp_path, "predictor", "fada", seed, fada)
        write_record(tmp_path, "predictor", "deformable-attention", seed, vanilla)
    write_record(tmp_path, "predictor", "cnn", 0, 0.40)
    write_record(tmp_path, "branches", "box-and-mask-branch", 0, 0.3, revision=1)
    write_record(tmp_path, "branches", "without-box-branch", 0, 0.3, revision=1)
    for seed, vpq in enumerate([0.60, 0.62, 0.64]):
        write_record(tmp_path, "main", "fiptr-oracle-bev-query-selection", seed, vpq)
        write_record(tmp_path, "main", "fiptr-oracle-bev", seed, vpq - 0.1)
    rows, beyond = claims.figure_rows(tmp_path, "small")
    assert [label for label, _ in rows] == ["FADA beats vanilla deformable attention (Table 2)",
                                            "FADA beats the CNN predictor (Table 2)",
                                            "The masks need the box branch (Table 6) [left: IoU near] (rev. 1)",
                                            "Two-stage query selection beats learned queries, oracle-bev"]  # fmt: skip
    assert beyond == 3  # the paper's claims that have run
    near, far = rows[0][1]
    assert (near.value, near.verdict) == (pytest.approx(10.0), "held")
    assert (far.value, far.verdict) == (0.0, "not separable from noise")  # VPQ far 30 on every seed of both
    assert near.interval == pytest.approx(interval([30, 31, 32], [20, 21, 22])) and far.interval == (0.0, 0.0)
    assert near.paper == pytest.approx(53.3 - 52.5)  # FipTR-T's VPQ near minus vanilla deformable attention's
    assert rows[1][1][0].interval is None and rows[2][1][0].paper == pytest.approx(59.0 - 5.2)  # IoU near
    assert rows[3][1][0].paper is None  # not the paper's: no numbers of its own
    fig = claims_figure(rows, ("VPQ near", "VPQ far"), beyond)
    left, right = fig.axes[:2]
    assert [t.get_text() for t in left.get_yticklabels()] == [label for label, _ in rows]
    low, high = left.get_xlim()
    assert low <= -9.0 and high < 59.0 - 5.2  # the panel spans this benchmark's differences (cnn's -9), not the paper's

    def drawn(ax, row):  # the lines of one row: its interval, its dot, the paper's mark
        return [line for line in ax.get_lines() if len(line.get_ydata()) and set(line.get_ydata()) == {row}]

    for ax, d in ((left, near), (right, far)):
        span, dot, paper = drawn(ax, 0)
        assert tuple(span.get_xdata()) == pytest.approx(d.interval) and span.get_color() == VERDICT_COLOURS[d.verdict]
        assert dot.get_xdata()[0] == pytest.approx(d.value) and dot.get_marker() == "o"
        assert to_rgba(dot.get_markerfacecolor()) == to_rgba(VERDICT_COLOURS[d.verdict])  # filled: several seeds
        # the paper's: near +0.8 within the axis; far +0.3, off an axis that spans 0 +- 0.08
        assert (paper.get_marker(), paper.get_xdata()[0]) == (("x", pytest.approx(d.paper)) if ax is left else
                                                              (">", ax.get_xlim()[1]))  # fmt: skip
    assert VERDICT_COLOURS["held"] != VERDICT_COLOURS["not separable from noise"]
    [dot, _] = drawn(left, 1)  # cnn: one seed, no interval
    assert to_rgba(dot.get_markerfacecolor()) == to_rgba("white") and dot.get_xdata()[0] == pytest.approx(-9.0)
    [_, arrow] = drawn(left, 2)  # the paper's +53.8 lies off the axis
    assert arrow.get_marker() == ">" and arrow.get_xdata()[0] == high
    assert [t.get_text() for t in left.texts] == ["+53.8"] and [t.get_text() for t in right.texts] == [
        "+0.3",
        "+0.6",
        "+32.5",
    ]
    dashed = [line for line in left.get_lines() if line.get_linestyle() == "--"]
    assert len(dashed) == 1 and np.asarray(dashed[0].get_ydata()).tolist() == [2.5, 2.5]  # after the paper's rows
    assert write_claims(tmp_path, "small") is True
    stem = claims.figure_stem(tmp_path, "small")
    assert stem.with_suffix(".png").stat().st_size > 0 and stem.with_suffix(".svg").is_file()
    assert "](claims.png) <!-- picture of " in claims_path(tmp_path, "small").read_text()


def test_the_picture_is_redrawn_exactly_when_what_it_shows_changes_and_check_draws_nothing(tmp_path):
    for seed in range(2):
        write_record(tmp_path, "predictor", "fada", seed, 0.3 + seed / 100)
        write_record(tmp_path, "predictor", "cnn", seed, 0.2 + seed / 50)
    png, svg = (claims.figure_stem(tmp_path, "small").with_suffix(s) for s in (".png", ".svg"))
    assert write_claims(tmp_path, "small", check=True) is True and not png.parent.exists()  # check writes nothing
    assert write_claims(tmp_path, "small") is True
    first = png.read_bytes(), svg.read_bytes()
    assert write_claims(tmp_path, "small") is False and (png.read_bytes(), svg.read_bytes()) == first
    again = tmp_path / "again"
    for p in (tmp_path / "small-predictor").rglob("record.json"):  # the same records elsewhere: the same bytes
        (again / p.relative_to(tmp_path)).parent.mkdir(parents=True)
        (again / p.relative_to(tmp_path)).write_bytes(p.read_bytes())
    write_claims(again, "small")
    assert (claims.figure_stem(again, "small").with_suffix(".png").read_bytes(), claims.figure_stem(
        again, "small").with_suffix(".svg").read_bytes()) == first  # fmt: skip
    svg.unlink()
    assert write_claims(tmp_path, "small", check=True) is True and not svg.exists()  # a missing picture is stale
    assert write_claims(tmp_path, "small") is True and svg.read_bytes() == first[1]
    write_record(tmp_path, "predictor", "cnn", 2, 0.5)  # a new seed: another picture
    assert write_claims(tmp_path, "small") is True and png.read_bytes() != first[0]
    for p in (tmp_path / "small-predictor").glob("runs/cnn"):
        import shutil

        shutil.rmtree(p)  # no claim has run any more: no picture and no link to one
    assert write_claims(tmp_path, "small") is True and not png.exists() and not svg.exists()
    assert "claims.png" not in claims_path(tmp_path, "small").read_text()


def test_a_suites_commit_rewrites_the_claims_picture_with_the_report(tmp_path):
    from benchmarks.git import refresh_results_page

    results = tmp_path / "results"
    for seed in range(2):
        write_record(results, "predictor", "fada", seed, 0.3 + seed / 100)
        write_record(results, "predictor", "cnn", seed, 0.2 + seed / 50)
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "results.md").write_text("no regions\n")
    stem = claims.figure_stem(results, "small")
    assert {stem.with_suffix(".png"), stem.with_suffix(".svg")} <= set(
        refresh_results_page(results / "small-predictor")
    )
    drawn = stem.with_suffix(".png").read_bytes()
    write_record(results, "predictor", "cnn", 2, 0.5)
    refresh_results_page(results / "small-predictor")
    assert stem.with_suffix(".png").read_bytes() != drawn


def test_no_picture_before_a_claim_has_run(tmp_path):
    write_record(tmp_path, "shared", "none-shared", 0, 0.3)  # the other side of its claims has not run
    write_claims(tmp_path, "small")
    assert (
        claims_path(tmp_path, "small").exists()
        and not claims.figure_stem(tmp_path, "small").with_suffix(".png").exists()
    )
    assert "claims.png" not in claims_path(tmp_path, "small").read_text()


def write_record(results: Path, suite: str, entry: str, seed: int, vpq_near: float, **kw) -> None:
    write_run_record(results, suite, entry, seed, (vpq_near, 0.3), **kw)


def test_a_claims_row_gives_the_difference_the_spreads_and_the_verdict_per_metric(tmp_path):
    for seed, (fada, vanilla) in enumerate([(0.30, 0.20), (0.31, 0.21), (0.32, 0.22)]):
        write_record(tmp_path, "predictor", "fada", seed, fada)
        write_record(tmp_path, "predictor", "deformable-attention", seed, vanilla)
    write_record(tmp_path, "predictor", "cnn", 0, 0.40, steps=2000, digest="d2")
    paper, beyond = claims_report(tmp_path, "small").split("## Beyond the paper")
    rows = {line.split(" | ")[0][2:]: line for line in paper.splitlines()[8:] if line}
    assert len(rows) == len(CLAIMS)
    assert sum(line.startswith("| ") for line in beyond.splitlines()[6:]) == len(BEYOND)
    da = rows["FADA beats vanilla deformable attention (Table 2)"]
    assert "| 3 / 3 | 1,000 (rev. 2) |" in da
    assert "VPQ near +10.0 (± 1.0 / 1.0): held" in da and "VPQ far +0.0 (± 0.0 / 0.0): not separable" in da
    cnn = rows["FADA beats the CNN predictor (Table 2)"]
    assert "| 3 / 1 | 1,000 (rev. 2) vs 2,000 (rev. 2); datasets differ |" in cnn
    assert "VPQ near -9.0 (± 1.0 / –): one seed" in cnn
    assert rows["FADA beats the RNN predictor (Table 2)"].endswith("| not run (rnn) |")
    assert "not run (fiptr-oracle-bev and dense-oracle-bev)" in rows[CLAIMS[0].text]


def test_a_row_against_a_reference_predictor_gives_the_trained_sides_budget(tmp_path):
    for seed, vpq in enumerate([0.60, 0.62, 0.64]):
        write_record(tmp_path, "main", "fiptr-oracle-bev", seed, vpq, steps=4000)
    folder = tmp_path / "small-main" / "runs" / "constant-velocity"
    folder.mkdir(parents=True)
    metrics = {"iou_near": 0.9, "iou_far": 0.8, "vpq_near": 0.89, "vpq_far": 0.2}
    record = {"entry": "constant-velocity", "reference": "constant-velocity", "seed": None, "metrics": metrics,
              "data_digest": "d1"}  # fmt: skip
    (folder / "record.json").write_text(json.dumps(record))
    row = next(line for line in claims_report(tmp_path, "small").splitlines()
               if line.startswith("| FipTR with perfect perception beats constant velocity"))  # fmt: skip
    # VPQ near: 62 ± 2 against an exact 89, t = -27 / (2 / sqrt(3)) = -23.4, p = 0.002
    assert "| 3 / 1 | 4,000 (rev. 2) | VPQ near -27.0 (± 2.0 / –): did not hold" in row
    assert "VPQ far +10.0 (± 0.0 / –): held" in row  # 30 on every seed: no spread, an exact difference


def test_the_scenario_table_marks_where_a_learned_predictor_beats_constant_velocity(tmp_path):
    def scenarios(highway: tuple[float, float], racetrack: tuple[float, float]) -> dict:
        return {s: {"iou_near": near, "iou_far": far, "vpq_near": near, "vpq_far": far, "samples": n}
                for s, (near, far), n in (("highway", highway, 102), ("racetrack", racetrack, 34))}  # fmt: skip

    def write(entry: str, seed: int | None, per_scenario: dict) -> None:
        folder = tmp_path / "small-main" / "runs" / entry / (f"seed{seed}" if seed is not None else "")
        folder.mkdir(parents=True)
        metrics = {"iou_near": 0.5, "iou_far": 0.4, "vpq_near": 0.5, "vpq_far": 0.4, "per_scenario": per_scenario}
        record = {"entry": entry, "seed": seed, "metrics": metrics, "config": {"train": {"steps": 4000}}}
        if seed is None:
            record["reference"] = entry
        (folder / "record.json").write_text(json.dumps(record))

    assert claims.scenario_table(tmp_path, "small") == []  # nothing to compare with yet
    write("constant-velocity", None, scenarios((0.96, 0.96), (0.44, 0.55)))
    for seed, (h, near, far) in enumerate([(0.70, 0.49, 0.50), (0.72, 0.50, 0.56), (0.74, 0.51, 0.62)]):
        write("fiptr-oracle-bev", seed, scenarios((h, h), (near, far)))
    write("dense-oracle-bev", 0, scenarios((0.90, 0.90), (0.60, 0.60)))
    head, rule, fiptr, dense = claims.scenario_table(tmp_path, "small")
    assert head == "| VPQ near / far minus constant-velocity | highway (102) | racetrack (34) |"
    # highway: 72 ± 2 against 96, t = -20.8; racetrack near 50 ± 1 against 44, t = 10.4, p = 0.009; far 56 ± 6
    # against 55, t = 0.29, p = 0.8
    assert fiptr == "| `fiptr-oracle-bev` (3 seeds) | -24.0↓ / -24.0↓ | +6.0↑ / +1.0 |"
    assert dense == "| `dense-oracle-bev` (1 seed) | -6.0? / -6.0? | +16.0? / +5.0? |"
    assert "| `dense-oracle-bev` (1 seed) |" in claims_report(tmp_path, "small")
    # the same against the other extrapolation, once it is scored: its own differences, its own table
    assert claims.scenario_table(tmp_path, "small", "occupancy-velocity") == []
    write("occupancy-velocity", None, scenarios((0.80, 0.78), (0.26, 0.35)))
    head, _, fiptr, _ = claims.scenario_table(tmp_path, "small", "occupancy-velocity")
    assert head == "| VPQ near / far minus occupancy-velocity | highway (102) | racetrack (34) |"
    assert fiptr == "| `fiptr-oracle-bev` (3 seeds) | -8.0↓ / -6.0↓ | +24.0↑ / +21.0↑ |"
    report = claims_report(tmp_path, "small")
    assert "minus occupancy-velocity's (velocities measured on the past occupancy)" in report
    assert report.index("minus constant-velocity |") < report.index("minus occupancy-velocity |")


def test_write_claims_rewrites_a_stale_report_and_check_writes_nothing(tmp_path, capsys):
    write_record(tmp_path, "shared", "none-shared", 0, 0.3)
    assert main(["--check", "--results", str(tmp_path)]) == 1
    assert "is stale" in capsys.readouterr().err and not claims_path(tmp_path, "small").exists()
    assert write_claims(tmp_path, "small") is True
    assert claims_path(tmp_path, "small").read_text() == claims_report(tmp_path, "small")
    assert main(["--check", "--results", str(tmp_path)]) == 0


def test_the_committed_claims_report_is_up_to_date_with_the_committed_records():
    assert not write_claims(RESULTS, "small", check=True), "run python -m benchmarks.claims --preset small"


def test_an_unknown_entry_in_a_claim_is_an_error_naming_it(tmp_path):
    from benchmarks.claims import Claim, claim_row
    from benchmarks.suites import MAIN

    with pytest.raises(ValueError, match="suite main has no entry 'fada'"):
        claim_row(Claim("x", MAIN, "fada", "static"), tmp_path, "small")
