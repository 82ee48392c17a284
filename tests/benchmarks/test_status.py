"""`fiptr-bench --status` on suite folders written by hand: every state a run can be in, and the training time left
worked out from the runs' paces."""

import json
import os
import time

import pytest

from benchmarks import cli
from benchmarks.status import LIVE_S, seconds_left, status_report, suite_status
from benchmarks.suites import SUITES, Entry, Suite
from fiptr.model import MODEL_REVISION
from simdata.config import to_dict

STEPS = 100
NOW = time.time()
STATIC = Entry("static", reference="static")
A = Entry("a", track="oracle-bev")
B = Entry("b", track="oracle-bev", overrides=("model.predictor.kind=cnn",))
C = Entry("c", track="oracle-bev", overrides=("model.predictor.kind=rnn",))
SUITE = Suite("mine", "a suite", (STATIC, A, B, C), seeds=3)


def write_record(folder, entry, seed, *, steps=STEPS, revision=MODEL_REVISION, train_seconds=300.0, **fields):
    folder.mkdir(parents=True, exist_ok=True)
    record = {"entry": entry.name, "preset": "tiny", "track": entry.track, "seed": seed, "model_revision": revision,
              "data_digest": "d1", "device": "cpu", "train_seconds": train_seconds,
              "metrics": {"vpq_near": 0.5, "vpq_far": 0.4}, **fields}  # fmt: skip
    if entry.trained:
        record["config"] = to_dict(entry.run_config("tiny", seed, steps))
    else:
        record["reference"] = entry.reference
    (folder / "record.json").write_text(json.dumps(record))
    age(folder)


def write_run(folder, entry, seed, *, live, steps=STEPS, checkpoint=True):
    """30 steps at 2 s each, validated at step 20 (its checkpoint, where it has one)."""
    folder.mkdir(parents=True)
    (folder / "run.json").write_text(json.dumps(to_dict(entry.run_config("tiny", seed, steps))))
    validation = {"step": 20, "split": "val", "vpq_near": 0.25, "vpq_far": 0.125}
    rows = [
        {"step": 10, "elapsed_s": 20.0},
        {"step": 20, "elapsed_s": 40.0},
        validation,
        {"step": 30, "elapsed_s": 60.0},
    ]
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if checkpoint:
        (folder / "checkpoint.pt").write_bytes(b"")  # only its presence is read
    age(folder, 5 if live else LIVE_S + 5)


def age(folder, seconds=10 * LIVE_S):
    for p in folder.iterdir():
        os.utime(p, (NOW - seconds, NOW - seconds))


def files(root):
    return {p: (p.stat().st_mtime_ns, p.stat().st_size) for p in root.rglob("*")}


@pytest.fixture
def suites(tmp_path):
    out = tmp_path / "mine"
    write_record(out / "runs" / "static", STATIC, None)
    write_record(out / "runs" / "a" / "seed0", A, 0, train_seconds=300.0)  # 3 s per step
    write_run(out / "runs" / "a" / "seed1", A, 1, live=True)  # 2 s per step
    write_record(out / "runs" / "b" / "seed0", B, 0, revision=MODEL_REVISION - 1)
    write_record(out / "runs" / "c" / "seed0", C, 0, revision=MODEL_REVISION - 1)
    write_run(out / "runs" / "c" / "seed1", C, 1, live=False)
    write_record(out / "runs" / "c" / "seed4", C, 4)  # a finished seed past the suite's, found on disk
    (out / "runs" / "c" / "seed7").mkdir()  # an unfinished one
    for seed in (0, 1):  # a suite beside it finished b's seeds 0 and 1
        write_record(tmp_path / "other" / "runs" / "bee" / f"seed{seed}", B, seed, train_seconds=1000.0)
    return out


def test_each_run_is_in_its_state_and_the_time_left_is_its_steps_to_train_at_its_pace(suites, tmp_path):
    before = files(tmp_path)
    runs = suite_status(suites, SUITE, preset="tiny", seeds=3, steps=STEPS, now=NOW)
    by = {(r.entry.name, r.seed): r for r in runs}
    assert list(by) == [("static", None), ("a", 0), ("a", 1), ("a", 2), ("b", 0), ("b", 1), ("b", 2), ("c", 0),
                        ("c", 1), ("c", 2), ("c", 4), ("c", 7)]  # fmt: skip
    assert by["static", None].state == "finished" and by["static", None].vpq == pytest.approx((50, 40))
    assert by["a", 0].state == "finished" and by["a", 0].seconds_per_step == pytest.approx(3.0)
    a1 = by["a", 1]
    assert (a1.state, a1.step, a1.checkpoint, a1.steps, a1.left) == ("training", 30, 20, STEPS, 70)
    assert a1.vpq == pytest.approx((25, 12.5)) and a1.validated == 20 and seconds_left(a1) == pytest.approx(140)
    assert by["a", 2].state == "to train" and seconds_left(by["a", 2]) == pytest.approx(STEPS * 2.5)  # a's mean
    # b's stale seed 0 and its seed 1 are the other suite's runs: nothing to train once seed 0 is deleted
    b0 = by["b", 0]
    assert (
        b0.state == "stale" and "model revision" in b0.note and "then reused: same as other/runs/bee/seed0" in b0.note
    )
    assert seconds_left(b0) == 0
    assert by["b", 1].state == "to reuse" and by["b", 1].note == "same as other/runs/bee/seed1"
    # b has no run with a pace: the track's here (a's 3 and 2, c's 2 and 3)
    assert by["b", 2].state == "to train" and seconds_left(by["b", 2]) == pytest.approx(STEPS * 2.5)
    c1 = by["c", 1]  # stopped: resumes from its checkpoint, step 20
    assert (c1.state, c1.left) == ("stopped", 80) and seconds_left(c1) == pytest.approx(160)
    assert by["c", 0].state == "stale" and seconds_left(by["c", 0]) == pytest.approx(STEPS * 2.5)  # c's 2 and 3
    assert by["c", 4].state == "finished" and (by["c", 7].state, by["c", 7].left) == ("beyond --seeds", 0)
    report = status_report(runs)
    assert "| a | 1 | training | step 30 of 100, checkpoint 20 | 25.0 / 12.5 (validation, step 20) | 2 min |" in report
    assert (
        "| c | 0 | stale (model revision 1; this code trains revision 2) | 100 steps to train | 50.0 / 40.0 (test)"
        in report
    )
    assert "12 runs: 3 finished, 1 training, 3 to train, 2 stale, 1 to reuse, 1 stopped, 1 beyond --seeds" in report
    total = 140 + 250 + 250 + 250 + 160 + 250  # a1, a2, b2, c0, c1, c2
    assert f"{total / 60:.0f} min of training left for one process" in report
    assert "refuses to start beside its stale runs" in report
    assert files(tmp_path) == before  # it writes nothing


def test_a_stopped_run_without_a_checkpoint_starts_again_and_a_run_folder_never_names_itself(tmp_path):
    out = tmp_path / "mine"
    write_record(out / "runs" / "a" / "seed0", A, 0)
    write_run(out / "runs" / "a" / "seed1", A, 1, live=False, checkpoint=False)
    (out / "runs" / "a" / "seed2").mkdir(parents=True)  # killed before its first log: run.json only
    (out / "runs" / "a" / "seed2" / "run.json").write_text(json.dumps(to_dict(A.run_config("tiny", 2, STEPS))))
    age(out / "runs" / "a" / "seed2")
    write_run(tmp_path / "other" / "runs" / "aye" / "seed3", A, 3, live=True)  # the same config as a's seed 3
    write_run(tmp_path / "other" / "runs" / "aye" / "seed4", A, 4, live=False)  # stopped: nothing under way
    runs = suite_status(out, Suite("mine", "", (A,), seeds=5), preset="tiny", seeds=5, steps=STEPS, now=NOW)
    states = [(r.state, r.left, r.note) for r in runs]
    assert states[1:3] == [("stopped", STEPS, ""), ("stopped", STEPS, "")]
    assert states[3] == (
        "to train",
        STEPS,
        "same config under way in other/runs/aye/seed3: reused if it finishes first",
    )
    assert states[4] == ("to train", STEPS, "")
    runs = suite_status(out, Suite("mine", "", (A,), seeds=5), preset="tiny", seeds=5, steps=50, now=NOW)
    assert runs[1].state == "stopped" and runs[1].left == 50  # no checkpoint: the suite rewrites run.json, retrains
    (out / "runs" / "a" / "seed1" / "checkpoint.pt").write_bytes(b"")
    runs = suite_status(out, Suite("mine", "", (A,), seeds=5), preset="tiny", seeds=5, steps=50, now=NOW)
    assert runs[1].state == "stale" and "its checkpoint trains another config (train.steps" in runs[1].note
    assert runs[1].left == 50 and runs[0].state == "stale" and "another config" in runs[0].note  # the record's too


def test_stale_for_another_dataset_a_reference_to_score_and_a_pace_from_the_suites_beside_it(tmp_path):
    out = tmp_path / "cams"
    x = Entry("x", track="cameras")
    write_record(out / "runs" / "static", STATIC, None, data_digest="d2")
    write_record(out / "runs" / "x" / "seed0", x, 0, data_digest="d2")
    beside = tmp_path / "beside" / "runs"
    write_record(beside / "y" / "seed0", x, 0, train_seconds=400.0)  # d1, 4 s per step
    write_record(beside / "y" / "seed1", x, 1, train_seconds=600.0)  # 6 s
    write_record(beside / "y" / "seed2", x, 2, train_seconds=5000.0, data_digest="d2")  # another dataset
    write_record(beside / "y" / "seed3", x, 3, train_seconds=10.0, device="cuda")  # another device
    write_record(beside / "y" / "seed4", x, 4, train_seconds=10.0, steps=50)  # another config: a pace all the same
    write_record(beside / "y" / "seed5", x, 5, train_seconds=700.0)  # 7 s
    before = files(tmp_path)
    suite = Suite("cams", "", (STATIC, Entry("occupancy-velocity", reference="occupancy-velocity"), x), seeds=3)
    runs = suite_status(out, suite, preset="tiny", seeds=3, steps=STEPS, now=NOW)  # the digest most runs have: d1
    assert [(r.state, r.left) for r in runs] == [("stale", 0), ("to score", 0), ("stale", 0), ("to reuse", 0),
                                                 ("to train", STEPS)]  # fmt: skip
    assert runs[0].note == "dataset d2; this command's is d1; rescored once its folder is deleted"
    assert seconds_left(runs[0]) == 0 and runs[3].note == "same as beside/runs/y/seed1"  # seed 2's is on d2
    # x has no run of its own with a pace: the pace is the median of d1's cpu runs beside it, 4, 6, 0.2 and 7 s per step
    assert runs[2].note == "dataset d2; this command's is d1; then reused: same as beside/runs/y/seed0"
    assert seconds_left(runs[4]) == pytest.approx(STEPS * 5.0)
    assert "(and" not in status_report(runs)  # nothing of unknown pace
    assert files(tmp_path) == before
    broken = out / "runs" / "x" / "seed0" / "record.json"
    broken.write_text(json.dumps({"entry": "x", "model_revision": MODEL_REVISION}))
    with pytest.raises(ValueError, match=rf"{broken}: expected a record whose metrics have vpq_near and vpq_far"):
        suite_status(out, suite, preset="tiny", seeds=3, steps=STEPS, now=NOW)


def test_a_copy_of_another_suites_run_is_shown_as_it_is_even_where_its_source_changed(tmp_path):
    out = tmp_path / "mine"
    write_record(tmp_path / "other" / "runs" / "aye" / "seed0", A, 0)
    write_record(out / "runs" / "a" / "seed0", A, 0, reused_from="other/runs/aye/seed0",
                 metrics={"vpq_near": 0.125, "vpq_far": 0.0625})  # fmt: skip  # the source since rescored
    before = files(tmp_path)
    [run] = suite_status(out, Suite("mine", "", (A,)), preset="tiny", seeds=1, steps=STEPS, now=NOW)
    assert (run.state, run.note, run.vpq) == ("reused", "from other/runs/aye/seed0", pytest.approx((12.5, 6.25)))
    assert files(tmp_path) == before  # the suite run refreshes a copy; --status leaves it as it is


def test_a_run_of_no_known_pace_says_so(tmp_path):
    out = tmp_path / "lone"
    write_record(out / "runs" / "static", STATIC, None)
    suite = Suite("lone", "", (STATIC, Entry("x", track="cameras")), seeds=1)
    runs = suite_status(out, suite, preset="tiny", seeds=1, steps=STEPS, now=NOW)
    assert [(r.state, seconds_left(r)) for r in runs] == [("finished", 0.0), ("to train", None)]
    report = status_report(runs)
    assert "| x | 0 | to train | 100 steps to train | – | unknown |" in report
    assert "< 1 min of training left for one process (and 1 run(s) of unknown pace)" in report


def test_the_cli_prints_the_status_and_refuses_what_it_cannot_show(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("FIPTR_DEBUG", raising=False)
    out = tmp_path / "tiny"
    write_record(out / "runs" / "static", STATIC, None)
    assert cli.main(["--suite", "tiny", "--preset", "tiny", "--out", str(out), "--status", "--only", "static",
                     "fiptr-oracle-bev"]) == 0  # fmt: skip
    shown = capsys.readouterr().out
    assert "| static | – | finished | – | 50.0 / 40.0 (test) | – |" in shown
    assert "| fiptr-oracle-bev | 0 | to train |" in shown and "constant-velocity" not in shown  # --only
    for argv, message in ((["--suite", "speed", "--status"], "speed suite"),
                          (["--status", "--only", "nope"], "no entry 'nope'; its entries: static, "),
                          (["--status", "--first-seed", "1"], "drop --first-seed"),
                          (["--status", "--report"], "not allowed with"),
                          (["--suite", "tiny", "--out", str(tmp_path / "no"), "--status"], "--status: ")):  # fmt: skip
        with pytest.raises(SystemExit):
            cli.main(
                ["--preset", "tiny", "--out", str(out), *(argv if "--suite" in argv else ["--suite", "tiny", *argv])]
            )
        assert message in capsys.readouterr().err
    assert SUITES["tiny"].entries[0].name == "static"
