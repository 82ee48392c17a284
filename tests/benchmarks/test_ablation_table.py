"""The oracle-bev ablations in one table: each row's seeds and mean ± std from its suite's records, its VPQ minus
the default model's in its own suite with Welch's verdict, and no mAP for a variant without a trained box branch."""

from functools import partial

from benchmarks.ablation_table import ROWS, ablation_lines, ablations_path
from benchmarks.claims import claims_path, write_claims
from tests.helpers import write_run_record

# the ablations' runs: 4,000 steps, a box branch unless a row trains without it
write_record = partial(write_run_record, steps=4000, box_loss=2.0)


def row(lines: list[str], text: str) -> list[str]:
    return next(line for line in lines if line.startswith(f"| {text} |") or f"| {text} |" in line).split(" | ")


def test_each_row_has_its_seeds_means_and_its_difference_to_the_default_model(tmp_path):
    for seed, (near_fada, near_rnn) in enumerate([(0.30, 0.20), (0.31, 0.21), (0.32, 0.22)]):
        write_record(tmp_path, "predictor", "fada", seed, (near_fada, 0.10 + seed / 100))  # far: 10, 11, 12
        write_record(tmp_path, "predictor", "rnn", seed, (near_rnn, 0.12 + seed / 100))  # far: 12, 13, 14
    write_record(tmp_path, "branches", "without-box-branch", 0, (0.35, 0.12), box_loss=0.0)
    write_record(tmp_path, "branches", "box-and-mask-branch", 0, (0.20, 0.10))  # the default, in the branches suite
    lines = ablation_lines(tmp_path, "small")
    assert len(lines) == 2 + len(ROWS)
    fiptr = row(lines, "**FipTR**")
    assert fiptr[2:9] == ["3", "4,000 (rev. 2)", "50.0 ± 0.0", "40.0 ± 0.0", "31.0 ± 1.0", "11.0 ± 1.0", "25.0 ± 0.0"]
    assert fiptr[10] == "–" and fiptr[11] == "53.3 / 33.6, mAP 24.4, mAVE 0.51 |"
    # near: means 21 against 31, variances 1 and 1: t = -12.2, RNN behind at 5 % (↓); far: 13 against 11,
    # variances 1 and 1: t = 2.45 on 4 degrees of freedom, p = 0.07, not separable (unmarked)
    rnn = row(lines, "RNN")
    assert rnn[4:8] == ["50.0 ± 0.0", "40.0 ± 0.0", "21.0 ± 1.0", "13.0 ± 1.0"] and rnn[10] == "-10.0↓ / +2.0"
    without_box = row(lines, "without the box branch")
    # against its own suite's default (20 / 10), not the predictor suite's (31 / 11); its mAP means nothing
    assert without_box[2] == "1" and without_box[8:11] == ["–", "–", "+15.0? / +2.0?"]
    assert without_box[11] == "IoU near 5.2, VPQ far 1.1 |"
    missing = row(lines, "CNN")
    assert missing[2:4] == ["–", "–"] and missing[-1] == "52.4 / 33.0 |"  # not run yet: the paper's still shown


def test_write_claims_writes_the_ablations_beside_the_claims_and_check_sees_either_stale(tmp_path):
    write_record(tmp_path, "predictor", "fada", 0, (0.3, 0.1))
    assert write_claims(tmp_path, "small") is True
    table = ablations_path(tmp_path, "small")
    assert table.parent == claims_path(tmp_path, "small").parent and "| 2 predictor | RNN | – |" in table.read_text()
    assert write_claims(tmp_path, "small", check=True) is False
    table.write_text("stale")
    assert write_claims(tmp_path, "small", check=True) is True and table.read_text() == "stale"
    assert write_claims(tmp_path, "small") is True and "| 2 predictor | RNN | – |" in table.read_text()
