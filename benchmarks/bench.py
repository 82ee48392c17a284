"""`fiptr bench --suite NAME --preset P --out DIR`: every entry of a suite trained (a child `fiptr train` per run,
so each run's peak memory is its own) and scored on the test split, one record per run, and the reports.

DIR/runs/ENTRY/seedK/ holds a run (train.log, metrics.jsonl, checkpoint.pt) and, once scored, record.json; the
suite skips runs that have a record and resumes a run that has only a checkpoint, so a killed suite continues
where it stopped. DIR/results.json and DIR/RESULTS.md are rewritten after every finished run, from every record
on disk (so two processes may run parts of one suite, `--only`). With `commit=True` (`--commit`) the records,
finished runs' training curves (metrics.jsonl) and reports are committed to git as they come, so a suite can
span sessions and machines; checkpoints, logs and running runs' curves are not committed. A run that some suite
beside DIR (a folder of DIR's parent) has already finished with the same resolved config, seed, dataset and
device (the default model is an entry of every ablation suite) is not trained again: its record is copied,
with `reused_from` naming it.
"""

from __future__ import annotations

import os
import platform
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from benchmarks.suites import Entry, Suite
from simdata.storage import MANIFEST, dataset_digest, read_manifest, write_json_atomic, write_text_atomic

if TYPE_CHECKING:
    from fiptr.config import RunConfig

METRIC_KEYS = ("iou_near", "iou_far", "vpq_near", "vpq_far")
RECORD = "record.json"


def run_suite(suite: Suite, *, preset: str, out: Path, data: Path | None = None, device: str = "cpu",
              seeds: int | None = None, first_seed: int = 0, steps: int | None = None, progress: bool = True,
              commit: bool = False, only: tuple[str, ...] = (),
              report_only: bool = False) -> list[dict[str, Any]]:  # fmt: skip
    """Run (or resume) `suite` (`seeds` per trained entry: first_seed to seeds - 1); return every finished run's
    record, in suite order (`finished_records`). With `only`, run just those entries (the reports still show every
    entry's finished runs); with `first_seed`, only the later seeds, so that a second process can train them while
    another trains the earlier ones; with `report_only`, none: the reports are rebuilt from the finished runs (the
    qualitative pictures too when `data` is given)."""
    if report_only and not (Path(out) / "runs").is_dir():
        raise ValueError(f"--report: {out} holds no suite runs (no {Path(out) / 'runs'})")
    if suite.name == "speed":
        return run_speed_suite(preset=preset, out=Path(out), data=data, progress=progress, commit=commit,
                               report_only=report_only)  # fmt: skip
    unknown = sorted(set(only) - {e.name for e in suite.entries})
    if unknown:
        raise ValueError(f"--only: suite {suite.name} has no entry {unknown[0]!r}; its entries: "
                         f"{', '.join(e.name for e in suite.entries)}")  # fmt: skip
    seeds = seeds or suite.seeds
    if not 0 <= first_seed < seeds:
        raise ValueError(f"--first-seed {first_seed}: expected 0 to {seeds - 1} (--seeds {seeds} trains seeds 0 to "
                         f"{seeds - 1})")  # fmt: skip
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = suite_dataset(out, data, preset, progress=progress, report_only=report_only)
    steps = steps or suite.steps
    digest = dataset_digest(read_manifest(data)) if data is not None and not report_only else None
    jobs = [(e, k) for e in suite.entries for k in (range(first_seed, seeds) if e.trained else [None])]
    bar = tqdm(jobs, desc=f"bench {suite.name}", unit="run", disable=not progress, dynamic_ncols=True)
    for entry, seed in bar:
        run_dir = _run_dir(out, entry, seed)
        path = run_dir / RECORD
        bar.set_postfix(run=f"{entry.name}" + (f" seed {seed}" if seed is not None else ""))
        if path.exists():
            continue
        if report_only or (only and entry.name not in only):
            continue
        assert data is not None and digest is not None
        run_dir.mkdir(parents=True, exist_ok=True)
        if entry.trained:
            assert seed is not None
            cmd = train_command(entry, seed, preset=preset, data=data, run_dir=run_dir, device=device, steps=steps)
            same = find_identical_run(out.parent, cmd, preset=preset, digest=digest)
            if same is not None:
                record = reused_record(entry, *same, root=out.parent)
            else:
                record = train_and_score(entry, seed, cmd=cmd, data=data, digest=digest, run_dir=run_dir,
                                         device=device)  # fmt: skip
        else:
            record = score_reference(entry, data)
        record = {"suite": suite.name, "preset": preset, "machine": machine(), **record}
        write_json_atomic(path, record)
        write_reports(out, suite, finished_records(out, suite))
        if commit:
            git_commit(
                out, f"bench {suite.name} ({preset}): {entry.name}" + (f" seed {seed}" if seed is not None else "")
            )
    from benchmarks.plots import write_qualitative

    pictures = write_qualitative(out, data, device=device) if data is not None else []
    records = finished_records(out, suite)
    write_reports(out, suite, records)  # after the pictures, which it links
    if commit and (pictures or report_only):
        git_commit(out, f"bench {suite.name} ({preset}): " + ("reports" if report_only else "qualitative pictures"))
    return records


def _run_dir(out: Path, entry: Entry, seed: int | None) -> Path:
    return out / "runs" / entry.name / (f"seed{seed}" if seed is not None else "")


def finished_records(out: Path, suite: Suite) -> list[dict[str, Any]]:
    """Every record of `suite`'s entries on disk, in suite order and then by seed, copies first brought up to date
    with their sources: the reports show each finished run, those of entries this process skips (`--only`) or has
    not reached, of seeds past its `--seeds`, or that a suite process beside it finished."""
    records = []
    for entry in suite.entries:
        if entry.trained:
            found = [p for p in (out / "runs" / entry.name).glob(f"seed*/{RECORD}") if p.parent.name[4:].isdigit()]
            paths = sorted(found, key=lambda p: int(p.parent.name[4:]))
        else:
            paths = [p for p in [_run_dir(out, entry, None) / RECORD] if p.exists()]
        records += [_refreshed(entry, path, root=out.parent) for path in paths]
    return records


def run_speed_suite(*, preset: str, out: Path, data: Path | None, progress: bool, commit: bool,
                    rows: tuple[tuple[str, str, tuple[str, ...]], ...] | None = None, steps: int = 3,
                    scenarios: tuple[str, ...] | None = None, frames: int = 20, report_only: bool = False,
                    matmul_sizes: tuple[int, ...] | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """The `speed` suite: benchmarks.model_speed's rows (FipTR and the dense baseline on both tracks; each in its
    own process) and the generator's frames/s per scenario, one record each; resumes like the others. The bf16
    matmul reference is measured once per call, before the first row that needs it."""
    import torch

    from benchmarks import generation_speed, model_speed
    from benchmarks.model_speed import MATMUL_SIZES
    from simdata.config import SCENARIOS

    out.mkdir(parents=True, exist_ok=True)
    data = suite_dataset(out, data, preset, progress=progress, report_only=report_only)
    jobs = [("model", r) for r in (rows or model_speed.ROWS)] + [("generator", s) for s in (scenarios or SCENARIOS)]
    records: list[dict[str, Any]] = []
    reference: dict[str, Any] = {}
    for kind, job in tqdm(jobs, desc="bench speed", unit="row", disable=not progress, dynamic_ncols=True):
        name = job[0] if kind == "model" else f"generator {job}"
        path = out / "runs" / name.replace(" ", "-").replace("(", "").replace(")", "") / RECORD
        if path.exists():
            records.append(_load(path))
            continue
        if report_only:
            continue
        assert data is not None
        if kind == "model":
            row, input_, overrides = job  # type: ignore[misc]
            result = model_speed.measure_in_child(data, preset, input_, "bf16", overrides, steps)
            reference = reference or model_speed.matmul_flops_per_s(torch.bfloat16, matmul_sizes or MATMUL_SIZES)
            record = {"entry": row, "kind": "model", "overrides": list(overrides),
                      **model_speed.with_reference(result, reference)}  # fmt: skip
        else:
            record = {"entry": name, "kind": "generator", "scenario": job,
                      **generation_speed.measure(preset, str(job), episodes=1, frames=frames)}  # fmt: skip
        record = {"suite": "speed", "preset": preset, "machine": machine(), **record}
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, record)
        records.append(record)
        write_speed_report(out, records)
        if commit:
            git_commit(out, f"bench speed ({preset}): {name}")
    write_speed_report(out, records)
    return records


def write_speed_report(out: Path, records: list[dict[str, Any]]) -> None:
    from benchmarks.model_speed import reference_note, table_header, table_row

    write_json_atomic(out / "results.json", {"suite": "speed", "records": records})
    models = [r for r in records if r["kind"] == "model"]
    gens = [r for r in records if r["kind"] == "generator"]
    lines = ["# Speed and memory", "", "`fiptr bench --suite speed`: one sample per forward pass for the latencies, "
             "the preset's batch for training; bf16 autocast; each model row in its own process.", "",
             *table_header(), *[table_row(r["entry"], r) for r in models], "",
             "| generator scenario | simulate ms/frame | render ms/frame | write ms/frame | labels ms/sample | "
             "frames/s/core |", "|---|---|---|---|---|---|",
             *[f"| {r['scenario']} | {r['sim_ms']:.1f} | {r['render_ms']:.1f} | {r['write_ms']:.1f} | "
               f"{r['labels_ms']:.1f} | {r['fps']:.0f} |" for r in gens]]  # fmt: skip
    notes = sorted({reference_note(r) for r in models if "matmul_n" in r})
    if notes:
        lines += ["", "Achieved FLOP/s are a fraction of the " + "; ".join(notes) + "."]
    if records:
        lines += ["", f"Machine: {records[-1].get('machine', '?')}."]
    write_text_atomic(out / "RESULTS.md", "\n".join(lines) + "\n")


def suite_dataset(out: Path, data: Path | None, preset: str, *, progress: bool, report_only: bool) -> Path | None:
    """The dataset a suite trains and scores on: `data`; else, unless the suite only rebuilds its reports (which
    need none), the preset's dataset in out/data."""
    if data is not None:
        return Path(data)
    return None if report_only else ensure_dataset(out / "data", preset, progress)


def ensure_dataset(root: Path, preset: str, progress: bool) -> Path:
    """The preset's dataset in `root`: generated (or its generation resumed) unless it is there."""
    if not (root / MANIFEST).exists():
        from simdata.config import PRESETS
        from simdata.generate import generate_dataset

        generate_dataset(PRESETS[preset], root, workers=max(1, min(os.cpu_count() or 1, 8)), preset=preset,
                         progress=progress)  # fmt: skip
    return root


def train_command(entry: Entry, seed: int, *, preset: str, data: Path, run_dir: Path, device: str,
                  steps: int | None) -> list[str]:  # fmt: skip
    from fiptr.config import PRESETS

    cmd = ["fiptr", "train", "--data", str(data), "--out", str(run_dir), "--preset", preset, "--input", entry.track,
           "--device", device, "--quiet", "--set", f"train.seed={seed}"]  # fmt: skip
    if steps is None and entry.steps_scale != 1.0:
        steps = round(PRESETS[preset].train.steps * entry.steps_scale)
    if steps is not None:
        cmd += ["--steps", str(steps)]
    for kv in entry.overrides:
        cmd += ["--set", kv]
    return cmd


def resolved_run(cmd: list[str]) -> tuple[RunConfig, str]:
    """What a `fiptr train` command line trains: its RunConfig and device."""
    from fiptr.cli import build_parser
    from fiptr.config import resolve_run_config

    args = build_parser()[0].parse_args(cmd[1:])
    run = resolve_run_config(args.preset, input=args.input, encoder=args.encoder, steps=args.steps, sets=args.set)
    return run, args.device


def find_identical_run(root: Path, cmd: list[str], *, preset: str,
                       digest: str) -> tuple[Path, dict[str, Any]] | None:  # fmt: skip
    """A finished run of any suite under `root` (the suites' common parent) that trained exactly what `cmd`
    would: its record's config (the checkpoint's) reads back as the same RunConfig, seed and steps included, of the
    same model revision, on a dataset of digest `digest` (`simdata.storage.dataset_digest` of `cmd`'s dataset) and
    the same device. The
    default model is an entry of every ablation suite; training is deterministic, so it is trained once. Records
    without that identity are never reused."""
    from fiptr.checkpoint import same_config
    from fiptr.model import MODEL_REVISION

    run, device = resolved_run(cmd)
    for path in sorted(root.glob(f"*/runs/**/{RECORD}")):
        found = _load(path)
        if "reused_from" in found or found.get("preset") != preset:
            continue  # a copy (name the original) or another preset's
        if (
            found.get("data_digest") == digest
            and found.get("device") == device
            and found.get("model_revision", 1) == MODEL_REVISION
            and same_config(found.get("config"), run)
        ):
            return path, found
    return None


def _refreshed(entry: Entry, path: Path, *, root: Path) -> dict[str, Any]:
    """The record at `path`; a copy is first brought up to date with its source (rescored since, say)."""
    record = _load(path)
    source = root / record.get("reused_from", "") / RECORD
    if "reused_from" in record and source.is_file():
        fresh = {"suite": record["suite"], **reused_record(entry, source, _load(source), root=root)}
        if fresh != record:
            write_json_atomic(path, fresh)
            record = fresh
    return record


def reused_record(entry: Entry, path: Path, found: dict[str, Any], *, root: Path) -> dict[str, Any]:
    """`found` (the record at `path`) under this entry's name, saying where it came from (its machine, times and
    memory are the source's)."""
    kept = {k: v for k, v in found.items() if k != "suite"}
    return {**kept, "entry": entry.name, "overrides": list(entry.overrides), "paper": entry.paper,
            "reused_from": os.path.relpath(path.parent, root)}  # fmt: skip


def train_and_score(entry: Entry, seed: int, *, cmd: list[str], data: Path, digest: str, run_dir: Path,
                    device: str) -> dict[str, Any]:  # fmt: skip
    """Run `cmd` (`train_command`'s, for this entry, seed and run_dir) in a child, then score its checkpoint."""
    from fiptr.train import CHECKPOINT

    resumed = (run_dir / CHECKPOINT).exists()
    argv = [sys.executable, "-m", "fiptr", *cmd[1:]] + (["--resume"] if resumed else [])
    start = time.perf_counter()
    with open(run_dir / "train.log", "a") as log:
        child = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        _, status, usage = os.wait4(child.pid, 0)  # this child's own peak memory (and its loader workers')
    seconds = time.perf_counter() - start
    code = os.waitstatus_to_exitcode(status)
    if code != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed with exit code {code}; see {run_dir / 'train.log'}")
    metrics = score_checkpoint(run_dir / CHECKPOINT, data, device)
    return {"entry": entry.name, "kind": entry.kind, "track": entry.track, "seed": seed,
            "overrides": list(entry.overrides), "command": shlex.join(cmd), **run_identity(run_dir, digest, device),
            "resumed": resumed,
            "train_seconds": training_seconds(run_dir) or seconds, "samples_per_s": _last_samples_per_s(run_dir),
            "peak_rss_mib": usage.ru_maxrss / 1024, "metrics": metrics, "paper": entry.paper}  # fmt: skip


def run_identity(run_dir: Path, digest: str, device: str) -> dict[str, Any]:
    """What a run trained, for reuse by other suites: its checkpoint's config and model revision, the dataset
    digest, the device."""
    from fiptr.checkpoint import CHECKPOINT, load_checkpoint

    state = load_checkpoint(run_dir / CHECKPOINT).state
    return {"config": state["config"], "model_revision": state["model_revision"], "data_digest": digest,
            "device": device}  # fmt: skip


def score_checkpoint(checkpoint: Path, data: Path, device: str) -> dict[str, Any]:
    """The test-split metrics of a checkpoint, from `fiptr eval` in a child process: it reads the checkpoint
    with the code that wrote it, even when this (long-running) suite process imported an older version."""
    import json

    out = checkpoint.parent / "test.json"
    cmd = [sys.executable, "-m", "fiptr", "eval", "--data", str(data), "--checkpoint", str(checkpoint), "--device",
           device, "--pictures", "0", "--out", str(out), "--quiet"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"scoring {checkpoint} failed (exit code {done.returncode}): {done.stderr[-1500:]}")
    result = json.loads(out.read_text())
    return {k: v for k, v in result.items() if k not in ("predictor", "data", "split")}


def score_reference(entry: Entry, data: Path) -> dict[str, Any]:
    from fiptr.baselines.reference import build_predictor
    from fiptr.evaluate import evaluate
    from simdata.dataset import SimBEVDataset

    ds = SimBEVDataset(data, "test", cameras=False)
    predict = build_predictor(entry.kind, grid=ds.grid, dt_s=ds.config.sim.keyframe_s)
    metrics = evaluate(ds, predict, ds.grid, progress=False)
    return {"entry": entry.name, "kind": entry.kind, "track": "true present", "seed": None, "overrides": [],
            "command": f"fiptr eval --predictor {entry.kind}", "metrics": metrics, "paper": entry.paper}  # fmt: skip


def _values(record: dict[str, Any]) -> dict[str, float]:
    """A record's table values: IoU / VPQ in percent, and with a box branch mAP (percent) and mAVE (m/s)."""
    m = record["metrics"]
    out = {k: 100 * m[k] for k in METRIC_KEYS}
    if "detection" in m:
        out["map"], out["mave"] = 100 * m["detection"]["map"], m["detection"]["mave"]
    return out


def summarise(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per entry (in suite order): mean and sample standard deviation over seeds of each value."""
    rows: dict[str, dict[str, Any]] = {}
    for r in records:
        row = rows.setdefault(r["entry"], {"entry": r["entry"], "track": r["track"], "paper": r.get("paper") or {},
                                           "values": {}, "minutes": []})  # fmt: skip
        for k, v in _values(r).items():
            row["values"].setdefault(k, []).append(v)
        if "train_seconds" in r:
            row["minutes"].append(r["train_seconds"] / 60)
    out = []
    for row in rows.values():
        v = row.pop("values")
        row["runs"] = len(v["iou_near"])
        row["mean"] = {k: statistics.fmean(x) for k, x in v.items()}
        row["std"] = {k: statistics.stdev(x) if len(x) > 1 else 0.0 for k, x in v.items()}
        out.append(row)
    return out


def _cell(row: dict[str, Any], key: str, digits: int = 1) -> str:
    if key not in row["mean"]:
        return "–"
    m, s = row["mean"][key], row["std"][key]
    return f"{m:.{digits}f} ± {s:.{digits}f}" if row["runs"] > 1 else f"{m:.{digits}f}"


def _paper(p: dict[str, float], *keys: str) -> str:
    return " / ".join(str(p[k]) if k in p else "–" for k in keys) if p else "–"


def write_reports(out: Path, suite: Suite, records: list[dict[str, Any]]) -> None:
    summary = summarise(records)
    write_json_atomic(out / "results.json", {"suite": suite.name, "title": suite.title, "summary": summary,
                                             "records": records})  # fmt: skip
    det = suite.detection
    head = "| entry | track | runs | IoU near | IoU far | VPQ near | VPQ far |" + (" mAP | mAVE m/s |" if det else "")
    head += " train min | paper IoU n / f | paper VPQ n / f |" + (" paper mAP / mAVE |" if det else "")
    preset = f" --preset {records[0]['preset']}" if records and "preset" in records[0] else ""
    lines = [f"# {suite.title}", "", f"`fiptr bench --suite {suite.name}{preset}`; test split; mean ± std over seeds, "
             "percent. The paper's columns are its nuScenes numbers, for orientation only.", "", head,
             "|" + "---|" * (head.count("|") - 1)]  # fmt: skip
    for row in summary:
        cells = [_cell(row, k) for k in METRIC_KEYS] + ([_cell(row, "map"), _cell(row, "mave", 2)] if det else [])
        minutes = f"{statistics.fmean(row['minutes']):.1f}" if row["minutes"] else "–"
        p = row["paper"]
        papers = [_paper(p, "iou_near", "iou_far"), _paper(p, "vpq_near", "vpq_far")]
        papers += [_paper(p, "map", "mave")] if det else []
        lines.append(f"| {row['entry']} | {row['track']} | {row['runs']} | {' | '.join(cells)} | {minutes} | "
                     f"{' | '.join(papers)} |")  # fmt: skip
    copies = sorted({(r["entry"], r["reused_from"]) for r in records if "reused_from" in r})
    if copies:
        lines += ["", "Not retrained, the same config as another suite's run: " +
                  "; ".join(f"{e} is `{src}`" for e, src in copies) + "."]  # fmt: skip
    from benchmarks.plots import write_horizon_plot

    if write_horizon_plot(out, records):
        lines += ["", "![IoU and VPQ against the horizon](horizon.png)"]
    lines += [f"![FipTR and the dense baseline, {t}](qualitative_{t}.png)" for t in ("oracle-bev", "cameras")
              if (out / f"qualitative_{t}.png").exists()]  # fmt: skip
    if records:
        lines += ["", f"Machine: {records[-1].get('machine', '?')}."]
    write_text_atomic(out / "RESULTS.md", "\n".join(lines) + "\n")


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}, Python {platform.python_version()}"


def git_commit(out: Path, message: str) -> None:
    """Commit the suite's records and reports (not its checkpoints or data); a no-op outside a git work tree."""
    inside = subprocess.run(["git", "-C", str(out), "rev-parse", "--is-inside-work-tree"], capture_output=True)
    if inside.returncode != 0:
        return
    records = list(out.glob(f"runs/**/{RECORD}"))
    curves = [record.parent / "metrics.jsonl" for record in records]  # finished runs' curves, not a running one's
    found = [out / "results.json", out / "RESULTS.md", *out.glob("*.png"), *records, *curves]
    paths = [os.path.relpath(p, out) for p in found if p.exists()]
    if not paths:
        return
    _git(out, "add", "-f", "--", *paths)
    if _git(out, "diff", "--cached", "--quiet", "--", *paths, check=False).returncode == 0:
        return  # nothing new
    done = _git(out, "commit", "-q", "-m", message, "--", *paths, check=False)
    if done.returncode != 0:
        print(f"fiptr bench: warning: git commit in {out} failed: {done.stderr.strip()}", file=sys.stderr)


def _git(where: Path, *args: str, check: bool = True, attempts: int = 30) -> subprocess.CompletedProcess[str]:
    """Run git, waiting out another process's index.lock (two suites committing into one work tree)."""
    for _ in range(max(attempts, 1)):
        done = subprocess.run(["git", "-C", str(where), *args], capture_output=True, text=True)
        if "index.lock" not in done.stderr:
            break
        time.sleep(2)
    if check and done.returncode != 0:
        raise RuntimeError(f"git {' '.join(args)} in {where} failed: {done.stderr.strip()}")
    return done


def training_seconds(run_dir: Path) -> float:
    """Seconds the run trained, over all its sessions: metrics.jsonl's elapsed_s restarts at each --resume, so
    the total is the sum of each session's last value (a resumed run's own wall time would miss the earlier)."""
    import json

    total, last = 0.0, 0.0
    for line in (run_dir / "metrics.jsonl").read_text().splitlines():
        elapsed = json.loads(line).get("elapsed_s")
        if elapsed is None:
            continue
        if elapsed < last:  # a new session began
            total += last
        last = elapsed
    return total + last


def _last_samples_per_s(run_dir: Path) -> float | None:
    import json

    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    rows = [r for r in map(json.loads, lines) if "samples_per_s" in r]  # training steps, not validations
    return rows[-1]["samples_per_s"] if rows else None


def _load(path: Path) -> dict[str, Any]:
    import json

    return json.loads(path.read_text())
