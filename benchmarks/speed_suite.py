"""The `speed` suite: benchmarks.model_speed's rows (FipTR and the dense baseline on both tracks; each in its own
process) and the generator's frames/s per scenario, one record each in DIR/runs/ROW/record.json; it resumes like
the trained suites."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from tqdm import tqdm

from benchmarks.records import RECORD, load_record, machine, require_runs
from benchmarks.reports import write_speed_report
from benchmarks.runner import suite_dataset
from simdata.storage import write_json_atomic


def run_speed_suite(*, preset: str, out: Path, data: Path | None, progress: bool,
                    rows: tuple[tuple[str, str, tuple[str, ...]], ...] | None = None, steps: int = 3,
                    scenarios: tuple[str, ...] | None = None, frames: int = 20, report_only: bool = False,
                    matmul_sizes: tuple[int, ...] | None = None,
                    on_record: Callable[[str], None] | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Measure (or resume measuring) every row and scenario; the matmul reference (bf16 or fp32, as the rows run) is
    measured once per call, before the first row that needs it. `on_record(message)` after each new record, as in
    `run_suite`."""
    from benchmarks import generation_speed, model_speed
    from benchmarks.model_speed import MATMUL_SIZES
    from simdata.config import SCENARIOS

    if report_only:
        require_runs(out)
    out.mkdir(parents=True, exist_ok=True)
    data = suite_dataset(out, data, preset, progress=progress, report_only=report_only)
    jobs = [("model", r) for r in (rows or model_speed.ROWS)] + [("generator", s) for s in (scenarios or SCENARIOS)]
    records: list[dict[str, Any]] = []
    reference: dict[str, Any] = {}
    for kind, job in tqdm(jobs, desc="bench speed", unit="row", disable=not progress, dynamic_ncols=True):
        name = job[0] if kind == "model" else f"generator {job}"
        path = out / "runs" / name.replace(" ", "-").replace("(", "").replace(")", "") / RECORD
        if path.exists():
            records.append(dict(load_record(path)))
            continue
        if report_only:
            continue
        assert data is not None
        if kind == "model":
            row, input_, overrides = job  # type: ignore[misc]
            # the presets' precision (bf16 where the hardware multiplies it natively), the reference in the same
            result = model_speed.measure_in_child(data, preset, input_, "auto", overrides, steps)
            reference = reference or model_speed.matmul_flops_per_s(model_speed.reference_dtype("auto"),
                                                                    matmul_sizes or MATMUL_SIZES)  # fmt: skip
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
        if on_record is not None:
            on_record(f"bench speed ({preset}): {name}")
    write_speed_report(out, records)
    return records
