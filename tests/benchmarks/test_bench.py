"""fiptr-bench: the tiny suite runs every entry end to end with finite numbers, and a killed suite resumes
without redoing finished runs."""

import itertools
import json
import math
import shutil

import pytest

import benchmarks.runner as runner
from benchmarks.cli import main
from benchmarks.git import git, git_commit
from benchmarks.plots import seed0_checkpoint
from benchmarks.records import METRIC_KEYS, training_seconds
from benchmarks.runner import run_suite
from benchmarks.speed_suite import run_speed_suite
from benchmarks.suites import SUITES, Entry, Suite
from fiptr.model import MODEL_REVISION
from simdata.storage import dataset_digest, read_manifest, write_json_atomic


@pytest.fixture(autouse=True)
def opencv_charts():
    """The suites here draw their charts with the OpenCV fallback: the matplotlib charts have tests of their own
    (test_plots, test_scenarios), and drawing them after each of the tiny suite's 23 records took a quarter of its
    time. A MonkeyPatch of its own: the tests' monkeypatch.undo() leaves it in place."""
    from benchmarks import figures

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(figures, "have_matplotlib", lambda: False)
        yield


def test_tiny_suite_runs_every_suites_entries_with_finite_numbers(data, tmp_path):
    suite = SUITES["tiny"]
    names = {e.name for e in suite.entries}
    assert {"static", "constant-velocity", "occupancy-velocity", "fiptr-cameras", "fiptr-oracle-bev"} <= names
    ablations = ("predictor", "encoders", "shared", "matching", "branches", "pretrained")
    assert {"dense-oracle-bev", "dense-cameras", "fiptr-bevformer", "fiptr-cameras-query-selection"} <= names
    # every ablation entry runs, under its own name or as an identical run before it (a main-suite run; at `tiny`,
    # whose auxiliary loss is off, the no-aux entries are their siblings)
    same_as_before = ("fada", "multi-frame-mask", "bevdet4d-fada", "bevformer-fada", "none-shared",
                      "box-and-mask-branch", "scratch", "bevformer-scratch", "scratch-no-aux",
                      "lite0-no-aux")  # fmt: skip
    assert len(names) == 23 and all(any(n.endswith(e.name) for n in names) or e.name in same_as_before
                                    for s in ablations for e in SUITES[s].entries)  # fmt: skip
    out = tmp_path / "tiny"
    records = run_suite(suite, preset="tiny", out=out, data=data, steps=2, progress=False)
    assert [r["entry"] for r in records] == [e.name for e in suite.entries]
    for r in records:
        assert all(math.isfinite(r["metrics"][k]) and 0 <= r["metrics"][k] <= 1 for k in METRIC_KEYS)
    trained = [r for r in records if "reference" not in r]
    assert {r["model"] for r in trained} == {"fiptr", "dense"}
    assert all(r["train_seconds"] > 0 and r["peak_rss_mib"] > 50 and r["config"]["train"]["seed"] == 0
               and "fiptr train --config" in r["command"] for r in trained)  # fmt: skip
    references = {r["reference"] for r in records if "reference" in r}
    assert references == {"static", "constant-velocity", "occupancy-velocity"}
    results = json.loads((out / "results.json").read_text())
    assert len(results["summary"]) == len(suite.entries)
    table = (out / "RESULTS.md").read_text()
    assert "| constant-velocity | true present | 1 |" in table and "| fiptr-cameras | cameras | 1 |" in table
    assert "| occupancy-velocity | oracle-bev | 1 |" in table  # it reads what the oracle-bev models read
    assert "![IoU and VPQ against the horizon](horizon.png)" in table and (out / "horizon.png").exists()
    for track in ("oracle-bev", "cameras"):  # FipTR and the dense baseline on the same samples
        assert (out / f"qualitative_{track}.png").exists()
    fiptr = next(r for r in records if r["entry"] == "fiptr-oracle-bev")["metrics"]["detection"]
    assert 0 <= fiptr["map"] <= 1 and math.isfinite(fiptr["mave"])  # the box branch's detection metrics
    assert "detection" not in next(r for r in records if r["entry"] == "dense-oracle-bev")["metrics"]
    static = next(r for r in records if r["entry"] == "static")
    assert static["metrics"]["per_frame"]["0"]["iou_near"] == pytest.approx(1.0)  # the true present at t = 0


def test_a_killed_suite_resumes_without_redoing_finished_runs(data, tmp_path, monkeypatch):
    suite = Suite(
        "mini", "two runs", (Entry("static", reference="static"), Entry("fiptr", track="oracle-bev")), seeds=2
    )
    real_score, scored = runner.score_checkpoint, []

    def killed_while_scoring_seed_1(checkpoint, *args):
        scored.append(checkpoint.parent.name)
        if checkpoint.parent.name == "seed1":
            raise KeyboardInterrupt  # trained, checkpoint written, no record yet
        return real_score(checkpoint, *args)

    monkeypatch.setattr(runner, "score_checkpoint", killed_while_scoring_seed_1)
    with pytest.raises(KeyboardInterrupt):
        run_suite(suite, preset="tiny", out=tmp_path / "mini", data=data, steps=2, progress=False)
    runs = tmp_path / "mini" / "runs" / "fiptr"
    assert (runs / "seed0" / "record.json").exists() and not (runs / "seed1" / "record.json").exists()
    finished = {p: p.read_bytes() for p in tmp_path.glob("mini/runs/**/record.json")}
    monkeypatch.undo()
    monkeypatch.setattr(runner, "train_and_score", lambda *a, **k: pytest.fail("--report trained"))
    (tmp_path / "mini" / "RESULTS.md").unlink()
    reported = run_suite(suite, preset="tiny", out=tmp_path / "mini", progress=False, report_only=True)
    assert [(r["entry"], r["seed"]) for r in reported] == [("static", None), ("fiptr", 0)]
    assert "| fiptr | oracle-bev | 1 |" in (tmp_path / "mini" / "RESULTS.md").read_text()
    monkeypatch.undo()
    trained: list[int] = []
    real_train = runner.train_and_score

    def recording_train_and_score(*a, **k):
        trained.append(a[1])  # the seed
        return real_train(*a, **k)

    monkeypatch.setattr(runner, "train_and_score", recording_train_and_score)
    records = run_suite(suite, preset="tiny", out=tmp_path / "mini", data=data, steps=2, progress=False)
    assert trained == [1]  # static and seed 0 were not redone
    assert all(p.read_bytes() == b for p, b in finished.items())
    assert [(r["entry"], r["seed"]) for r in records] == [("static", None), ("fiptr", 0), ("fiptr", 1)]
    assert records[2]["resumed"] and not records[1]["resumed"]  # seed 1 continued from its checkpoint
    steps = [json.loads(line)["step"] for line in (runs / "seed1" / "metrics.jsonl").read_text().splitlines()]
    assert steps.count(2) == 2  # step 2 logged once (+ its validation), not retrained


def test_a_run_another_suite_finished_with_the_same_config_is_reused_not_retrained(data, tmp_path, monkeypatch):
    main_suite = Suite("main", "the default model", (Entry("fiptr-oracle-bev", track="oracle-bev"),))
    first = run_suite(main_suite, preset="tiny", out=tmp_path / "main", data=data, steps=2, progress=False)[0]
    ablation = Suite("predictor", "FADA or not", (
        Entry("fada", track="oracle-bev", overrides=("model.predictor.use_flow=true",)),  # the default: same run
        Entry("deformable-attention", track="oracle-bev", overrides=("model.predictor.use_flow=false",)),
        Entry("fada-3-steps", track="oracle-bev", overrides=("train.steps=3",)),  # --set wins over --steps 2
    ))  # fmt: skip
    trained: list[str] = []
    real_train = runner.train_and_score

    def recording_train_and_score(*a, **k):
        trained.append(a[0].name)  # the entry's
        return real_train(*a, **k)

    monkeypatch.setattr(runner, "train_and_score", recording_train_and_score)
    fada, vanilla, longer = run_suite(ablation, preset="tiny", out=tmp_path / "ablation", data=data, steps=2,
                                      progress=False)  # fmt: skip
    assert trained == ["deformable-attention", "fada-3-steps"]
    assert fada["metrics"] == first["metrics"] and fada["reused_from"] == "main/runs/fiptr-oracle-bev/seed0"
    assert fada["entry"] == "fada" and fada["overrides"] == ["model.predictor.use_flow=true"]
    assert "reused_from" not in vanilla and "reused_from" not in longer
    runs = tmp_path / "ablation" / "runs"
    assert (runs / "deformable-attention" / "seed0" / "checkpoint.pt").exists()
    assert not (runs / "fada" / "seed0" / "checkpoint.pt").exists()
    assert json.loads((runs / "fada" / "seed0" / "record.json").read_text()) == fada
    report = (tmp_path / "ablation" / "RESULTS.md").read_text()
    assert "another suite's run: fada seed 0 is `main/runs/fiptr-oracle-bev/seed0`." in report
    assert first["config"]["train"]["steps"] == 2 and first["device"] == "cpu"
    assert first["data_digest"] == dataset_digest(read_manifest(data))
    run = ablation.entries[0].run_config("tiny", 0, steps=2)
    source = tmp_path / "main" / "runs" / "fiptr-oracle-bev" / "seed0" / "record.json"
    # another dataset, device, model revision (or a record from before revisions were kept), or a record from before
    # configs were kept
    assert first["model_revision"] == MODEL_REVISION
    for field, value in (("data_digest", "0" * 64), ("device", "cuda"), ("model_revision", None), ("config", None)):
        write_json_atomic(source, {k: v for k, v in {**first, field: value}.items() if v is not None})
        assert runner.find_identical_run(tmp_path, run, device="cpu", preset="tiny",
                                         digest=first["data_digest"]) is None  # fmt: skip
    write_json_atomic(source, {**first, "metrics": {**first["metrics"], "iou_near": 0.5}})  # rescored since
    reported = run_suite(ablation, preset="tiny", out=tmp_path / "ablation", progress=False, report_only=True)
    assert reported[0]["metrics"]["iou_near"] == 0.5  # the copy follows its source
    assert json.loads((runs / "fada" / "seed0" / "record.json").read_text())["metrics"]["iou_near"] == 0.5
    assert seed0_checkpoint(tmp_path / "ablation", "fada") == source.parent / "checkpoint.pt"  # for the pictures
    retrained = {**first, "model_revision": MODEL_REVISION + 1, "metrics": {**first["metrics"], "iou_near": 0.25}}
    write_json_atomic(source, retrained)  # another run now: the copy keeps the one it copied
    reported = run_suite(ablation, preset="tiny", out=tmp_path / "ablation", progress=False, report_only=True)
    assert reported[0]["metrics"]["iou_near"] == 0.5 and reported[0]["model_revision"] == MODEL_REVISION
    write_json_atomic(source, first)
    # ablation/runs/fada (a copy) sorts before main/: the new copy still names the original
    again = run_suite(Suite("z", "copy", (ablation.entries[0],)), preset="tiny", out=tmp_path / "z", data=data,
                      steps=2, progress=False)  # fmt: skip
    assert again[0]["reused_from"] == "main/runs/fiptr-oracle-bev/seed0" and len(trained) == 2


def test_every_report_shows_the_runs_the_suite_process_skips_or_has_not_reached_and_later_seeds(data, tmp_path,
                                                                                        monkeypatch):  # fmt: skip
    suite = Suite("mini", "two entries", (Entry("fiptr", track="oracle-bev"), Entry("static", reference="static")))
    out = tmp_path / "mini"
    run_suite(suite, preset="tiny", out=out, data=data, progress=False, only=("static",))
    reports: list[list[str]] = []
    real_write = runner.write_reports

    def recording_write_reports(o, s, rs):
        reports.append([r["entry"] for r in rs])
        real_write(o, s, rs)

    monkeypatch.setattr(runner, "write_reports", recording_write_reports)
    records = run_suite(suite, preset="tiny", out=out, data=data, steps=2, progress=False, only=("fiptr",))
    assert reports == [["fiptr", "static"]] * 2  # after fiptr's run and at the end; static was not dropped
    assert [r["entry"] for r in records] == ["fiptr", "static"]
    assert "| static |" in (out / "RESULTS.md").read_text()
    monkeypatch.undo()
    run_suite(suite, preset="tiny", out=out, data=data, steps=2, seeds=2, progress=False, only=("fiptr",))
    reported = run_suite(suite, preset="tiny", out=out, progress=False, report_only=True)  # the suite's 1 seed
    assert [(r["entry"], r["seed"]) for r in reported] == [("fiptr", 0), ("fiptr", 1), ("static", None)]
    assert "| fiptr | oracle-bev | 2 |" in (out / "RESULTS.md").read_text()  # seed 1 is not dropped


def test_first_seed_leaves_the_earlier_seeds_to_another_process(data, tmp_path):
    suite = Suite("mini", "one entry", (Entry("fiptr", track="oracle-bev"),))
    out = tmp_path / "mini"
    records = run_suite(suite, preset="tiny", out=out, data=data, steps=2, seeds=3, first_seed=2, progress=False)
    assert [r["seed"] for r in records] == [2] and records[0]["config"]["train"]["seed"] == 2
    assert sorted(p.name for p in (out / "runs" / "fiptr").iterdir()) == ["seed2"]  # seeds 0 and 1 not started
    with pytest.raises(ValueError, match="--first-seed 3: expected 0 to 2"):
        run_suite(suite, preset="tiny", out=tmp_path / "new", seeds=3, first_seed=3, progress=False)
    assert not (tmp_path / "new").exists()  # refused before any folder or dataset is made


def test_a_suite_refuses_to_start_beside_a_run_this_code_would_not_reproduce(data, tmp_path, monkeypatch):
    """A record of another model revision, config or dataset would be skipped as finished and averaged with the
    new runs: the suite names it and trains nothing, unless its entry is not one the command runs."""
    suite = Suite("mini", "two entries", (Entry("static", reference="static"), Entry("fiptr", track="oracle-bev")))
    out = tmp_path / "mini"
    first = run_suite(suite, preset="tiny", out=out, data=data, steps=2, progress=False)
    static, seed0 = out / "runs" / "static" / "record.json", out / "runs" / "fiptr" / "seed0" / "record.json"
    write_json_atomic(seed0, {k: v for k, v in first[1].items() if k != "model_revision"})  # predates revision 2
    monkeypatch.setattr(runner, "train_and_score", lambda *a, **k: pytest.fail("trained beside a stale run"))
    why = rf"runs/fiptr/seed0 \(model revision 1; this code trains revision {MODEL_REVISION}\)"
    with pytest.raises(ValueError, match=rf"mini: 1 finished run\(s\) .*: {why}\. Delete .*git rm -r.*rm -r"):
        run_suite(suite, preset="tiny", out=out, data=data, steps=2, seeds=2, progress=False)
    assert not (out / "runs" / "fiptr" / "seed1").exists()  # refused before the first new run
    with pytest.raises(ValueError, match=why):  # seed 0 is not the command's, but the report would average it
        run_suite(suite, preset="tiny", out=out, data=data, steps=2, seeds=2, first_seed=1, progress=False)
    with pytest.raises(ValueError, match=why):  # without --data: refused before OUT/data is generated for nothing
        run_suite(suite, preset="tiny", out=out, steps=2, progress=False)
    assert not (out / "data").exists()
    assert [r["seed"] for r in run_suite(suite, preset="tiny", out=out, data=data, progress=False,
                                         only=("static",))] == [None, 0]  # fmt: skip  # fiptr not the command's
    write_json_atomic(static, {**first[0], "data_digest": "f" * 64})
    ours = dataset_digest(read_manifest(data))[:12]
    with pytest.raises(ValueError, match=rf"2 finished run\(s\) .*: runs/static \(dataset ffffffffffff; this "
                                         rf"command's is {ours}\); {why}"):  # fmt: skip
        run_suite(suite, preset="tiny", out=out, data=data, steps=2, progress=False)
    assert len(run_suite(suite, preset="tiny", out=out, progress=False, report_only=True)) == 2  # as they are
    write_json_atomic(static, first[0])
    write_json_atomic(seed0, first[1])
    with pytest.raises(ValueError, match=r"runs/fiptr/seed0 \(another config: train.steps: 2 there, 3 here\)"):
        run_suite(suite, preset="tiny", out=out, data=data, steps=3, progress=False)
    monkeypatch.undo()
    records = run_suite(suite, preset="tiny", out=out, data=data, steps=2, seeds=2, first_seed=1, progress=False)
    assert [r["seed"] for r in records] == [None, 0, 1]  # seed 0 is of this code: seed 1 trained beside it
    write_json_atomic(seed0, {k: v for k, v in first[1].items() if k != "model_revision"})
    shutil.rmtree(seed0.parent)  # what the message asks for: seed 0 is retrained
    again = run_suite(suite, preset="tiny", out=out, data=data, steps=2, progress=False)[1]
    assert again["model_revision"] == MODEL_REVISION and not again["resumed"]


def test_bench_flags_are_checked(tmp_path, capsys):
    for argv, message in ((["--suite", "nope"], "invalid choice"), (["--data", str(tmp_path)], "no manifest")):
        with pytest.raises(SystemExit) as e:
            main(["--out", str(tmp_path / "b"), *argv])
        assert e.value.code == 2 and message in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "typo"), "--report"])
    assert e.value.code == 2
    assert "holds no suite runs" in capsys.readouterr().err and not (tmp_path / "typo").exists()


def test_an_entrys_run_config_scales_the_presets_steps_for_the_camera_track():
    from fiptr.config import RUN_PRESETS

    cams, oracle, dense, selection = (next(e for e in SUITES["main"].entries if e.name == n)
                                      for n in ("fiptr-cameras", "fiptr-oracle-bev", "dense-oracle-bev",
                                                "fiptr-oracle-bev-query-selection"))  # fmt: skip
    hour = next(e for e in SUITES["pretrained"].entries if e.name == "scratch")
    run = hour.run_config("small", 2)
    assert run.train.steps == round(RUN_PRESETS["small"].train.steps * 0.375) == 1500 and run.train.seed == 2
    assert run.model.encoder.input == "cameras" and run.model.kind == "fiptr"
    assert cams.run_config("small", 0).train.steps == RUN_PRESETS["small"].train.steps  # as long as oracle-bev
    assert not cams.run_config("small", 0).model.decoder.query_selection
    assert selection.run_config("small", 0).model.decoder.query_selection
    assert oracle.run_config("small", 0).train.steps == RUN_PRESETS["small"].train.steps
    assert oracle.run_config("small", 0).model.encoder.input == "oracle-bev"
    assert cams.run_config("small", 0, steps=3).train.steps == 3  # a suite's or the command's steps win
    assert dense.run_config("small", 0).model.kind == "dense" and dense.trained


def test_a_run_trains_the_config_it_was_given_through_fiptr_train_config(data, tmp_path):
    """The child's argv carries the config file, not flags; the checkpoint holds that very config."""
    from fiptr.checkpoint import load_checkpoint
    from simdata.config import to_dict

    entry = Entry("queries-6", overrides=("model.decoder.queries=6",))
    run = entry.run_config("tiny", 1, steps=2)
    record = runner.train_and_score(entry, 1, run=run, data=data, digest="d", folder=tmp_path / "r", device="cpu")
    assert load_checkpoint(tmp_path / "r" / "checkpoint.pt").state["config"] == to_dict(run) == record["config"]
    assert record["command"].startswith(f"fiptr train --config {tmp_path / 'r' / 'run.json'} ")
    assert "--resume" not in record["command"]  # the command that reproduces the run, whether or not it resumed
    assert record["model"] == "fiptr" and run.model.decoder.queries == 6 and run.train.seed == 1


def test_training_seconds_add_up_the_sessions_of_a_resumed_run(tmp_path):
    rows = [{"step": 1, "elapsed_s": 5.0}, {"step": 2, "elapsed_s": 9.0}, {"step": 2, "split": "val"},
            {"step": 3, "elapsed_s": 2.0}, {"step": 4, "elapsed_s": 4.5}]  # fmt: skip
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert training_seconds(tmp_path) == 9.0 + 4.5


def test_training_seconds_leave_out_a_pause_but_not_a_slow_stretch(tmp_path):
    """Steps logged every 10 at 5 s a step; the process is stopped for 90 min between steps 40 and 50, and later
    runs 10x slower for a while (another training beside it): the pause counts at the median rate, the slow
    stretch as it was."""
    seconds = [50.0] * 10  # the intervals that end at steps 10..100
    seconds[4] += 90 * 60
    seconds[7] = seconds[8] = 500.0
    rows = [{"step": 10 * (i + 1), "elapsed_s": e} for i, e in enumerate(itertools.accumulate(seconds))]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert training_seconds(tmp_path) == pytest.approx(8 * 50.0 + 2 * 500.0)


def test_speed_suite_measures_each_row_and_resumes(data, tmp_path, monkeypatch):
    rows = (("fiptr", "oracle-bev", ()), ("dense (bevdet4d)", "cameras", ("model.kind=dense",)))
    kw = {"preset": "tiny", "out": tmp_path, "data": data, "progress": False, "rows": rows,
          "steps": 1, "scenarios": ("highway",), "frames": 8, "matmul_sizes": (128, 256)}  # fmt: skip
    from fiptr.precision import uses_bf16

    bf16 = uses_bf16("auto", "cpu")  # the presets' precision: bf16 only where this CPU multiplies it natively
    records = run_speed_suite(**kw)
    assert [r["entry"] for r in records] == ["fiptr", "dense (bevdet4d)", "generator highway"]
    for r in records[:2]:
        assert r["train_samples_per_s"] > 0 and r["params_M"] > 0 and r["gflops_per_sample"] > 0
        assert all(math.isfinite(v) and v > 0 for v in r["latency_ms"].values())
        # no upper bound: the test's 128/256 matmuls under-fill the cores, so on a busy machine the model's
        # achieved FLOP/s can beat them (CI at 12256d1 measured 1.44); the ratio itself is checked below
        assert r["fraction_of_matmul"] > 0 and r["peak_rss_MiB"] > 50
        assert r["matmul_n"] in (128, 256) and r["matmul_dtype"] == ("bfloat16" if bf16 else "float32")
        assert r["amp"] == ("bf16" if bf16 else "fp32")
        assert r["fraction_of_matmul"] == pytest.approx(r["achieved_gflops_per_s"] / r["matmul_gflops_per_s"])
    assert records[1]["model"] == "dense" and records[1]["input"] == "cameras" and records[2]["fps"] > 0
    report = (tmp_path / "RESULTS.md").read_text()
    assert f"| dense (bevdet4d) | cameras | {records[1]['amp']} |" in report
    assert f"{records[1]['matmul_dtype']} matmul reference" in report
    monkeypatch.setattr("benchmarks.model_speed.measure_in_child", lambda *a, **k: pytest.fail("re-measured"))
    assert run_speed_suite(**kw) == records
    (tmp_path / "runs" / "fiptr" / "record.json").unlink()
    assert run_speed_suite(**kw, report_only=True) == records[1:]  # --report measures nothing


def test_a_commit_waits_out_another_suites_git_lock(tmp_path):
    import subprocess
    import threading

    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "RESULTS.md").write_text("table\n")
    lock = tmp_path / ".git" / "index.lock"
    lock.write_text("")  # another suite is committing
    threading.Timer(1.0, lock.unlink).start()
    cfg = ["-c", "user.name=t", "-c", "user.email=t@t"]
    git(tmp_path, *cfg, "add", "RESULTS.md")
    git(tmp_path, *cfg, "commit", "-q", "-m", "first")
    log = subprocess.run(["git", "-C", str(tmp_path), "log", "--format=%s"], capture_output=True, text=True)
    assert log.stdout == "first\n" and not lock.exists()
    lock.write_text("")
    with pytest.raises(RuntimeError, match="index.lock"):  # a lock that stays names itself
        git(tmp_path, "add", "RESULTS.md", attempts=2)


def test_git_commit_of_a_suite_in_results_rewrites_the_claims_report_and_results_page(tmp_path, monkeypatch):
    import subprocess

    for who in ("AUTHOR", "COMMITTER"):
        monkeypatch.setenv(f"GIT_{who}_NAME", "t")
        monkeypatch.setenv(f"GIT_{who}_EMAIL", "t@t")
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    suite = tmp_path / "results" / "small-main"
    suite.mkdir(parents=True)
    (suite / "RESULTS.md").write_text("# title\n\n| entry | VPQ |\n|---|---|\n| fiptr | 1.0 |\n\nmore\n")
    (tmp_path / "docs").mkdir()
    page = tmp_path / "docs" / "results.md"
    page.write_text("intro\n<!-- results: small-main -->\nold table\n<!-- /results -->\nend\n")
    readme = tmp_path / "README.md"
    readme.write_text("# x\n<!-- results: small-main -->\n<!-- /results -->\n")
    git_commit(suite, "first")
    table = "\n| entry | VPQ |\n|---|---|\n| fiptr | 1.0 |\n\n"
    assert page.read_text() == f"intro\n<!-- results: small-main -->\n{table}<!-- /results -->\nend\n"
    assert readme.read_text() == f"# x\n<!-- results: small-main -->\n{table}<!-- /results -->\n"
    files = subprocess.run(["git", "-C", str(tmp_path), "ls-files"], capture_output=True, text=True).stdout.split()
    assert files == ["README.md", "docs/results.md", "results/small-claims/ABLATIONS.md",
                     "results/small-claims/RESULTS.md", "results/small-main/RESULTS.md"]  # fmt: skip
    claims = (tmp_path / "results" / "small-claims" / "RESULTS.md").read_text()
    assert "| – | – | not run (fiptr-oracle-bev and dense-oracle-bev) |" in claims
    status = subprocess.run(["git", "-C", str(tmp_path), "status", "--porcelain"], capture_output=True, text=True)
    assert status.stdout == ""  # the page is committed with the report


def test_git_commit_commits_the_suites_files_that_exist_and_only_when_new(tmp_path, monkeypatch, capsys):
    import subprocess

    for who in ("AUTHOR", "COMMITTER"):
        monkeypatch.setenv(f"GIT_{who}_NAME", "t")
        monkeypatch.setenv(f"GIT_{who}_EMAIL", "t@t")
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    suite = tmp_path / "small-main"
    (suite / "runs" / "fiptr" / "seed0").mkdir(parents=True)
    (suite / "runs" / "fiptr" / "seed0" / "record.json").write_text("{}")
    (suite / "runs" / "fiptr" / "seed0" / "checkpoint.pt").write_text("weights")
    (suite / "runs" / "fiptr" / "seed0" / "metrics.jsonl").write_text('{"step": 10}\n')
    (suite / "runs" / "fiptr" / "seed0" / "run.json").write_text("{}")  # what its record's command trains
    (suite / "runs" / "fiptr" / "seed1").mkdir()
    (suite / "runs" / "fiptr" / "seed1" / "metrics.jsonl").write_text('{"step": 10}\n')  # still training
    (suite / "RESULTS.md").write_text("table\n")  # no results.json yet
    (suite / "horizon.svg").write_text("<svg/>")  # the charts, PNG and SVG
    git_commit(suite, "first")
    git_commit(suite, "nothing new")
    log = subprocess.run(["git", "-C", str(tmp_path), "log", "--format=%s"], capture_output=True, text=True)
    files = subprocess.run(["git", "-C", str(tmp_path), "ls-files"], capture_output=True, text=True).stdout.split()
    assert log.stdout == "first\n" and capsys.readouterr().err == ""
    assert files == [
        "small-main/RESULTS.md",
        "small-main/horizon.svg",
        "small-main/runs/fiptr/seed0/metrics.jsonl",
        "small-main/runs/fiptr/seed0/record.json",
        "small-main/runs/fiptr/seed0/run.json",
    ]  # not the checkpoint, nor seed 1's partial curve
