"""fiptr-bench --workers / --suite paper: the jobs a schedule plans (order, finished runs left out, identical runs
keyed alike), how the workers take them (never more at once than asked, an identical run waits for the one under
way, nothing new after a failure), and a real two-worker run of tiny entries end to end."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmarks.cli import main, schedule_summary
from benchmarks.records import RECORD, run_dir
from benchmarks.schedule import (
    PAPER,
    SCORING_S,
    Job,
    child_env,
    fits_within,
    job_argv,
    job_seconds,
    plan_jobs,
    run_jobs,
    stop_children,
    suite_folder,
    under_way_elsewhere,
)
from benchmarks.status import RunStatus
from benchmarks.suites import ABLATIONS, MAIN, SUITES, Entry, Suite
from simdata.lock import folder_lock

TOY = Suite(
    "toy",
    "a reference and three trained entries, two of one config",
    (
        Entry("static", reference="static"),
        Entry("a"),
        Entry("b", overrides=("model.predictor.kind=cnn",)),
        Entry("a-again", overrides=("model.predictor.use_flow=true",)),
    ),  # fmt: skip
    seeds=2,
)


def finish(folder: Path, entry: Entry, seed: int | None) -> None:
    path = run_dir(folder, entry, seed) / RECORD
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("{}")


def test_jobs_go_seed_major_references_first_and_leave_finished_runs_out(tmp_path):
    jobs = plan_jobs([(TOY, tmp_path)], preset="tiny")
    assert [(j.entries, j.seed) for j in jobs] == [(("static",), None), (("a",), 0), (("b",), 0), (("a-again",), 0),
                                                   (("a",), 1), (("b",), 1), (("a-again",), 1)]  # fmt: skip
    # the default predictor is FADA: "a-again" trains what "a" trains, seed for seed, and only that
    keys = {(j.entries[0], j.seed): j.key for j in jobs}
    assert keys["a", 0] == keys["a-again", 0] != keys["a", 1] == keys["a-again", 1]
    assert len({keys["a", 0], keys["b", 0], keys["a", 1], keys["b", 1]}) == 4
    assert json.loads(keys["b", 1] or "{}")["model"]["predictor"]["kind"] == "cnn"

    finish(tmp_path, TOY.entries[0], None)
    finish(tmp_path, TOY.entries[2], 0)
    left = plan_jobs([(TOY, tmp_path)], preset="tiny", seeds=3, first_seed=1, only=("a", "b"))
    assert [(j.entries, j.seed) for j in left] == [(("a",), 1), (("b",), 1), (("a",), 2), (("b",), 2)]
    assert [(j.entries, j.seed) for j in plan_jobs([(TOY, tmp_path)], preset="tiny", only=("static", "b"))] == [
        (("b",), 1)
    ]


def test_a_run_another_process_holds_is_left_out_with_the_runs_identical_to_it(tmp_path):
    jobs = plan_jobs([(TOY, tmp_path)], preset="tiny")
    held = run_dir(tmp_path, TOY.entries[1], 0)  # "a" seed 0, which "a-again" seed 0 trains too
    assert {j.run_folder for j in jobs} >= {held, None}
    left_out = under_way_elsewhere(jobs, held=lambda folder: folder == held)
    assert [(j.entries, j.seed) for j in left_out] == [(("a",), 0), (("a-again",), 0)]
    assert under_way_elsewhere(jobs, held=lambda folder: False) == []


def test_the_paper_is_the_main_table_then_the_ablations_each_in_preset_suite(tmp_path):
    assert PAPER == (MAIN, *ABLATIONS) and [s.name for s in PAPER][:2] == ["main", "predictor"]
    assert suite_folder(tmp_path, "small", MAIN) == tmp_path / "small-main"


def test_a_job_is_one_child_suite_process_of_its_entry_and_seed(tmp_path):
    job = Job(TOY, tmp_path / "toy", ("a",), 2, "{}")
    argv = job_argv(job, preset="tiny", data=tmp_path / "ds", device="cpu", steps=5, commit=True)
    assert argv[:3] == [sys.executable, "-m", "benchmarks"]
    flags = " ".join(argv[3:])
    assert f"--suite toy --preset tiny --out {tmp_path / 'toy'} --data {tmp_path / 'ds'}" in flags
    assert "--only a --seeds 3 --first-seed 2 --steps 5 --commit" in flags and "--debug" not in flags
    debug = job_argv(job, preset="tiny", data=tmp_path, device="cpu", steps=None, commit=False, debug=True)
    assert debug[-1] == "--debug"
    references = Job(TOY, tmp_path / "toy", ("static",))
    argv = job_argv(references, preset="tiny", data=tmp_path, device="cpu", steps=None, commit=False)
    assert "--seeds" not in argv and "--steps" not in argv and argv[-2:] == ["--only", "static"]
    assert job.log == tmp_path / "toy" / "logs" / "a-seed2.log" and references.log.name == "references.log"


def test_children_share_out_the_threads_unless_the_caller_set_them(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr("os.cpu_count", lambda: 8)
    assert child_env(2)["OMP_NUM_THREADS"] == "4" and child_env(16)["OMP_NUM_THREADS"] == "1"
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    assert child_env(2)["OMP_NUM_THREADS"] == "3"


class FakeChild:
    """A child that ends after `polls` polls with `code`, logging its start and end in `events`."""

    def __init__(self, job, events, polls, code):
        self.job, self.events, self.polls, self.code, self.returncode = job, events, polls, code, None
        events.append(("start", job.name))

    def poll(self):
        self.polls -= 1
        if self.polls <= 0 and self.returncode is None:
            self.returncode = self.code
            self.events.append(("end", self.job.name))
        return self.returncode


def fake_run(jobs, workers, polls=None, fail=(), fits=None):
    events: list[tuple[str, str]] = []

    def launch(job):
        return FakeChild(job, events, (polls or {}).get(job.name, 2), 1 if job.name in fail else 0)

    outcome = run_jobs(jobs, launch, workers=workers, fits=fits, progress=False, poll_s=0)
    assert [name for kind, name in events if kind == "start"] == [j.name for j in outcome.ran]
    return (events, outcome.failed) if fits is None else (events, outcome)


def most_at_once(events):
    now = peak = 0
    for kind, _ in events:
        now += 1 if kind == "start" else -1
        peak = max(peak, now)
    return peak


def test_workers_take_the_jobs_in_order_never_more_at_once_than_asked(tmp_path):
    jobs = [Job(TOY, tmp_path, (f"e{i}",), 0, str(i)) for i in range(5)]
    events, failed = fake_run(jobs, workers=2, polls={"toy/e0 seed 0": 5})
    assert failed == [] and most_at_once(events) == 2
    assert [name for kind, name in events if kind == "start"] == [j.name for j in jobs]
    # e0 runs long: the second worker goes through e1, e2 and e3 meanwhile
    assert events.index(("end", "toy/e0 seed 0")) > events.index(("start", "toy/e3 seed 0"))
    events, _ = fake_run(jobs, workers=1)
    assert most_at_once(events) == 1


def test_an_identical_run_waits_for_the_one_under_way_and_others_go_past_it(tmp_path):
    first, same, other = (Job(TOY, tmp_path, (n,), 0, k) for n, k in (("a", "K"), ("a-again", "K"), ("b", "L")))
    events, failed = fake_run([first, same, other], workers=2, polls={first.name: 4})
    assert failed == []
    assert events.index(("start", other.name)) < events.index(("start", same.name))  # b went past it
    assert events.index(("end", first.name)) < events.index(("start", same.name))  # then it found a finished run


def test_after_a_failure_no_job_starts_and_the_running_ones_finish(tmp_path):
    jobs = [Job(TOY, tmp_path, (f"e{i}",), 0, str(i)) for i in range(4)]
    events, failed = fake_run(jobs, workers=2, polls={"toy/e0 seed 0": 1, "toy/e1 seed 0": 4}, fail={"toy/e0 seed 0"})
    assert failed == [jobs[0]]
    assert ("start", "toy/e2 seed 0") not in events and ("end", "toy/e1 seed 0") in events


def test_a_job_that_does_not_fit_the_hours_left_is_left_for_later_and_shorter_ones_go_on(tmp_path):
    jobs = [Job(TOY, tmp_path, (f"e{i}",), 0, str(i)) for i in range(4)]
    hours = {"e0": 0.5, "e1": 1.5, "e2": None, "e3": 0.9}  # e2: a pace nobody knows yet
    clock = [1000.0]

    def estimate(job: Job) -> float | None:
        h = hours[job.entries[0]]
        return None if h is None else 3600 * h

    fits = fits_within(1.0, estimate, clock=lambda: clock[0])
    events, outcome = fake_run(jobs, workers=1, fits=fits)
    assert [j.entries[0] for j in outcome.ran] == ["e0", "e2", "e3"] and outcome.left == [jobs[1]]
    assert outcome.failed == [] and most_at_once(events) == 1
    clock[0] += 0.2 * 3600  # later the same 0.9 h no longer ends within the hour
    assert not fits(jobs[3]) and fits(jobs[0])


def test_two_workers_run_a_suites_entries_end_to_end_leaving_out_one_under_way_elsewhere(data, tmp_path, capsys):
    out = tmp_path / "tiny"
    argv = ["--suite", "tiny", "--preset", "tiny", "--out", str(out), "--data", str(data), "--steps", "2",
            "--workers", "2", "--only", "static", "fiptr-oracle-bev", "dense-oracle-bev", "--quiet"]  # fmt: skip
    suite = SUITES["tiny"]
    entries = {e.name: e for e in suite.entries}
    busy = run_dir(out, entries["fiptr-oracle-bev"], 0)
    with folder_lock(busy):  # another process trains it
        assert main(argv) == 0
    captured = capsys.readouterr()
    assert "left out, under way in another process: tiny/fiptr-oracle-bev seed 0" in captured.err
    assert captured.out.startswith("2 jobs run") and not (busy / RECORD).exists()
    assert main(argv) == 0 and capsys.readouterr().out.startswith("1 job run")
    records = {name: json.loads((run_dir(out, entries[name], None if name == "static" else 0) / RECORD).read_text())
               for name in ("static", "fiptr-oracle-bev", "dense-oracle-bev")}  # fmt: skip
    assert records["dense-oracle-bev"]["config"]["model"]["kind"] == "dense"
    assert records["fiptr-oracle-bev"]["config"]["train"]["steps"] == 2 and "vpq_near" in records["static"]["metrics"]
    assert sorted(p.name for p in (out / "logs").iterdir()) == [
        "dense-oracle-bev-seed0.log",
        "fiptr-oracle-bev-seed0.log",
        "references.log",
    ]
    results = json.loads((out / "results.json").read_text())
    assert {"static", "fiptr-oracle-bev", "dense-oracle-bev"} == {r["entry"] for r in results["records"]}
    assert main(argv) == 0 and capsys.readouterr().out.startswith("0 jobs run")

    # seed 1 of each, at the pace seed 0 trained: 2 steps and the scoring, which take more than 36 seconds
    pace = records["fiptr-oracle-bev"]["train_seconds"] / 2
    seed1 = plan_jobs([(suite, out)], preset="tiny", seeds=2, steps=2, only=("fiptr-oracle-bev",))
    assert [j.seed for j in seed1] == [1]
    digest = records["fiptr-oracle-bev"]["data_digest"]
    assert job_seconds(seed1[0], preset="tiny", steps=2, device="cpu", digest=digest) == pytest.approx(
        2 * pace + SCORING_S
    )
    assert main([*argv, "--seeds", "2", "--hours", "0.01"]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("0 jobs run") and "estimated to end past --hours 0.01" in printed
    assert "tiny/fiptr-oracle-bev seed 1" in printed and not (run_dir(out, entries["dense-oracle-bev"], 1)).exists()


def test_the_paper_refuses_flags_of_one_suite_and_speed_refuses_workers(tmp_path, capsys):
    for extra in (["--only", "static"], ["--first-seed", "1"]):
        with pytest.raises(SystemExit):
            main(["--suite", "paper", "--out", str(tmp_path), *extra])
        assert "--suite paper runs every entry" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--suite", "speed", "--out", str(tmp_path), "--workers", "2"])
    assert "drop --workers" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--suite", "paper", "--out", str(tmp_path), "--status"])
    assert "no suite of the paper" in capsys.readouterr().err
    for nothing in ("--status", "--report"):  # --hours bounds what trains; these train nothing
        with pytest.raises(SystemExit):
            main(["--suite", "main", "--out", str(tmp_path), nothing, "--hours", "1"])
        assert "--hours is for a command that trains" in capsys.readouterr().err


def test_a_typo_is_refused_before_a_dataset_is_generated_for_the_schedule(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--suite", "tiny", "--preset", "tiny", "--out", str(tmp_path / "t"), "--workers", "2", "--only", "nope"])
    assert "nope" in capsys.readouterr().err and not (tmp_path / "t" / "data").exists()


def test_the_summary_sums_the_training_left_over_the_suites_and_shares_it_among_the_workers():
    entry = MAIN.entries[3]
    runs = [RunStatus(entry, 0, "to train", left=1800, seconds_per_step=2.0),  # 1 h
            RunStatus(entry, 1, "stopped", left=900, seconds_per_step=4.0),  # 1 h
            RunStatus(entry, 2, "finished"), RunStatus(entry, 3, "to train", left=10)]  # fmt: skip
    assert schedule_summary(runs, started=2, suites=6, workers=4) == (
        "The paper: 2 of 6 suites started, 4 runs; 2.0 h of training left for one process, about 30 min with "
        "--workers 4 (and 1 run(s) of unknown pace)."
    )
    assert schedule_summary(runs[:3], started=1, suites=6, workers=1).endswith("2.0 h of training left.")


def test_stopping_the_schedule_stops_each_childs_whole_process_group(tmp_path):
    """A child that starts a grandchild (as a suite child starts `fiptr train`) and ignores SIGTERM: after the
    grace both are gone."""
    code = ("import signal, subprocess, sys, time\n"
            "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
            "g = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(120)'])\n"
            "print(g.pid, flush=True)\n"
            "time.sleep(120)\n")  # fmt: skip
    children = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, start_new_session=True)
                for _ in range(2)]  # fmt: skip
    grandchildren = [int(c.stdout.readline()) for c in children]  # type: ignore[union-attr]
    stop_children(children, grace_s=0.5)
    assert all(c.returncode == -signal.SIGKILL for c in children)
    for pid in grandchildren:  # killed; reparented, it may linger as a zombie until its new parent reaps it
        assert gone(pid, within_s=10.0), f"grandchild {pid} still runs"


def gone(pid: int, within_s: float) -> bool:
    """Whether process `pid` has ended (or is a zombie) within `within_s`: a SIGKILLed process on a busy CPU
    may still show as running for a moment, until the kernel next schedules it."""
    stat = Path(f"/proc/{pid}/stat")
    deadline = time.monotonic() + within_s
    while True:
        try:
            if stat.read_text().split(") ")[1].startswith(("Z", "X")):
                return True
        except FileNotFoundError:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)


def test_python_m_benchmarks_offers_the_paper_suite_and_workers():
    done = subprocess.run([sys.executable, "-m", "benchmarks", "--help"], capture_output=True, text=True)
    assert "paper" in done.stdout and "--workers" in done.stdout


def test_the_papers_status_shows_each_started_suite_and_the_training_left_in_all(tmp_path, capsys):
    (tmp_path / "small-main" / "runs").mkdir(parents=True)
    assert main(["--suite", "paper", "--out", str(tmp_path), "--status", "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"main in {tmp_path / 'small-main'} (preset small):") and "predictor in" not in out
    trained = sum(e.trained for e in MAIN.entries) * MAIN.seeds
    assert out.rstrip().endswith(
        f"The paper: 1 of 6 suites started, {trained + 3} runs; < 1 min of training left for "
        f"one process, about < 1 min with --workers 2 (and {trained} run(s) of unknown pace)."
    )
