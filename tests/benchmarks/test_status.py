"""`fiptr-bench --status` on suite folders written by hand: every state a run can be in, and the training time left
worked out from the runs' paces."""

import json
import os

import pytest

from benchmarks import cli
from benchmarks.status import LIVE_S, seconds_left, status_report, suite_status
from benchmarks.suites import SUITES, Entry, Suite
from fiptr.model import MODEL_REVISION
from simdata.config import to_dict

STEPS = 100
A = Entry("a", track="oracle-bev")
B = Entry("b", track="oracle-bev", overrides=("model.predictor.kind=cnn",))
C = Entry("c", track="oracle-bev", overrides=("model.predictor.kind=rnn",))
SUITE = Suite("mine", "a suite", (Entry("static", reference="static"), A, B, C), seeds=3)


def write_record(folder, entry, seed, *, vpq=(0.5, 0.4), revision=MODEL_REVISION, train_seconds=300.0):
    folder.mkdir(parents=True, exist_ok=True)
    record = {"entry": entry.name, "preset": "tiny", "track": entry.track, "seed": seed, "model_revision": revision,
              "data_digest": "d1", "device": "cpu", "train_seconds": train_seconds,
              "metrics": {"vpq_near": vpq[0], "vpq_far": vpq[1]}}  # fmt: skip
    if entry.trained:
        record["config"] = to_dict(entry.run_config("tiny", seed, STEPS))
    else:
        record["reference"] = entry.reference
    (folder / "record.json").write_text(json.dumps(record))


def write_run_under_way(folder, entry, seed):
    """30 steps at 2 s each, the checkpoint (its validation) at step 20."""
    folder.mkdir(parents=True)
    (folder / "run.json").write_text(json.dumps(to_dict(entry.run_config("tiny", seed, STEPS))))
    validation = {"step": 20, "split": "val", "vpq_near": 0.25, "vpq_far": 0.125}
    rows = [
        {"step": 10, "elapsed_s": 20.0},
        {"step": 20, "elapsed_s": 40.0},
        validation,
        {"step": 30, "elapsed_s": 60.0},
    ]
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


@pytest.fixture
def suites(tmp_path):
    out = tmp_path / "mine"
    write_record(out / "runs" / "static", SUITE.entries[0], None)
    write_record(out / "runs" / "a" / "seed0", A, 0, train_seconds=300.0)  # 3 s per step
    write_run_under_way(out / "runs" / "a" / "seed1", A, 1)  # 2 s per step
    write_record(out / "runs" / "b" / "seed0", B, 0, revision=MODEL_REVISION - 1)
    write_record(out / "runs" / "c" / "seed0", C, 0, revision=MODEL_REVISION - 1)
    write_record(out / "runs" / "c" / "seed4", C, 4)  # a seed past the suite's, found on disk
    other = tmp_path / "other"  # a suite beside it finished b's seeds 0 and 1
    for seed in (0, 1):
        write_record(other / "runs" / "bee" / f"seed{seed}", B, seed, train_seconds=1000.0)
    return out


def test_each_run_is_in_its_state_and_the_time_left_is_its_steps_at_its_pace(suites):
    now = (suites / "runs" / "a" / "seed1" / "metrics.jsonl").stat().st_mtime + 5
    runs = suite_status(suites, SUITE, preset="tiny", seeds=3, steps=STEPS, now=now)
    by = {(r.entry.name, r.seed): r for r in runs}
    assert list(by) == [("static", None), ("a", 0), ("a", 1), ("a", 2), ("b", 0), ("b", 1), ("b", 2), ("c", 0),
                        ("c", 1), ("c", 2), ("c", 4)]  # fmt: skip
    assert by["static", None].state == "finished" and by["static", None].vpq == pytest.approx((50, 40))
    assert by["a", 0].state == "finished" and by["a", 0].seconds_per_step == pytest.approx(3.0)
    under_way = by["a", 1]
    assert (under_way.state, under_way.step, under_way.checkpoint, under_way.steps) == ("training", 30, 20, STEPS)
    assert under_way.vpq == pytest.approx((25, 12.5)) and seconds_left(under_way) == pytest.approx(70 * 2.0)
    assert by["a", 2].state == "to train" and seconds_left(by["a", 2]) == pytest.approx(STEPS * 2.5)  # a's mean
    # b's stale seed 0 and its seed 1 are the other suite's runs: nothing to train once it is deleted
    assert by["b", 0].state == "stale" and "model revision" in by["b", 0].note and "other/runs/bee/seed0" in by[
        "b", 0].note and seconds_left(by["b", 0]) == 0  # fmt: skip
    assert by["b", 1].state == "to reuse" and by["b", 1].note == "same as other/runs/bee/seed1"
    # no run of b here has a pace: the track's here (a's two runs and c's seed 4: 3, 2, 3)
    assert by["b", 2].state == "to train" and seconds_left(by["b", 2]) == pytest.approx(STEPS * 8 / 3)
    assert by["c", 0].state == "stale" and seconds_left(by["c", 0]) == pytest.approx(STEPS * 3.0)  # c's seed 4
    assert by["c", 4].state == "finished"
    report = status_report(runs)
    assert "| a | 1 | training | step 30 of 100, checkpoint 20 | 25.0 / 12.5 (validation, step 20) | 2 min |" in report
    assert "11 runs: 3 finished, 1 training, 4 to train, 2 stale, 1 to reuse" in report
    total = 140 + 250 + 800 / 3 + 300 + 300 + 300  # a1, a2, b2, c0, c1, c2
    assert f"{total / 60:.0f} min of training left for one process" in report
    assert "refuses to start beside its stale runs" in report


def test_a_run_not_logged_for_a_while_is_stopped_and_a_run_of_no_known_pace_says_so(suites, tmp_path):
    log = suites / "runs" / "a" / "seed1" / "metrics.jsonl"
    runs = suite_status(suites, SUITE, preset="tiny", seeds=3, steps=STEPS, now=log.stat().st_mtime + LIVE_S + 1)
    assert next(r for r in runs if r.entry.name == "a" and r.seed == 1).state == "stopped"
    lone = tmp_path / "lone"  # nothing trained on its track anywhere: no pace to go by
    write_record(lone / "runs" / "static", SUITE.entries[0], None)
    cameras = Suite("cams", "cameras", (Entry("static", reference="static"), Entry("x", track="cameras")), seeds=1)
    runs = suite_status(lone, cameras, preset="tiny", seeds=1, steps=STEPS)
    assert [(r.state, seconds_left(r)) for r in runs] == [("finished", 0.0), ("to train", None)]
    assert "| x | 0 | to train | 100 steps | – | unknown |" in status_report(runs)
    assert "(and 1 run(s) of unknown pace)" in status_report(runs)


def test_a_same_config_under_way_beside_it_is_named(suites, tmp_path):
    write_run_under_way(tmp_path / "other" / "runs" / "aye" / "seed2", A, 2)
    runs = suite_status(suites, SUITE, preset="tiny", seeds=3, steps=STEPS)
    a2 = next(r for r in runs if r.entry.name == "a" and r.seed == 2)
    assert a2.state == "to train" and "under way in other/runs/aye/seed2" in a2.note


def test_the_cli_prints_the_status_and_refuses_what_it_cannot_show(tmp_path, capsys):
    out = tmp_path / "tiny"
    tiny = SUITES["tiny"]
    static = next(e for e in tiny.entries if e.name == "static")
    write_record(out / "runs" / "static", static, None)
    os.environ.pop("FIPTR_DEBUG", None)
    assert cli.main(["--suite", "tiny", "--preset", "tiny", "--out", str(out), "--status", "--only", "static",
                     "fiptr-oracle-bev"]) == 0  # fmt: skip
    shown = capsys.readouterr().out
    assert (
        "| static | – | finished | – | 50.0 / 40.0 (test) | – |" in shown
        and "| fiptr-oracle-bev | 0 | to train" in shown
    )
    assert "constant-velocity" not in shown  # --only
    for argv, message in ((["--suite", "speed", "--status"], "speed suite"),
                          (["--status", "--only", "nope"], "no entry 'nope'"),
                          (["--status", "--report"], "not allowed with")):  # fmt: skip
        with pytest.raises(SystemExit):
            cli.main(
                ["--preset", "tiny", "--out", str(out), *(argv if "--suite" in argv else ["--suite", "tiny", *argv])]
            )
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["--suite", "tiny", "--preset", "tiny", "--out", str(tmp_path / "typo"), "--status"])
    assert "--status: " in capsys.readouterr().err
