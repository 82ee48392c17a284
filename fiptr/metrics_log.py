"""A run's log: metrics.jsonl, the record (one JSON object per logged step or validation), and with
`fiptr train --tensorboard` a TensorBoard mirror of it in RUN/tensorboard/ (every number of each record as a
scalar under "train/" or "val/", and a prediction picture per validation), which needs the `tensorboard` package.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from simdata.storage import write_text_atomic

METRICS = "metrics.jsonl"
TENSORBOARD_DIR = "tensorboard"


def read_metrics(run_dir: Path) -> list[dict[str, Any]]:
    """The records of run_dir/metrics.jsonl in the order logged. A last line cut short (no newline yet: a run
    killed while it wrote, or one still writing) is left out; any other broken line is a ValueError naming file
    and line."""
    path = Path(run_dir) / METRICS
    text = path.read_text()
    lines = text.splitlines()
    records = []
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as e:
            if number == len(lines) and not text.endswith("\n"):  # MetricsLog writes a record and its newline at once
                break
            raise ValueError(f"{path}: line {number} is not a JSON record ({e.msg})") from None
        if not isinstance(record, dict):
            raise ValueError(f"{path}: line {number} is {type(record).__name__}, expected a JSON object")
        records.append(record)
    return records


def truncate_metrics(path: Path, step: int) -> None:
    """Drop the records after `step` (those of a killed run past its last checkpoint), so that a resumed run
    logs every step once; rewritten under a temporary name, then renamed."""
    if not path.exists():
        return
    kept = [line for line in path.read_text().splitlines(keepends=True) if _record_step(line) <= step]
    write_text_atomic(path, "".join(kept))


def _record_step(line: str) -> float:
    try:
        return float(json.loads(line)["step"])
    except (ValueError, KeyError, TypeError):
        return math.inf  # a line cut short by the kill


def require_tensorboard() -> None:
    """ImportError naming what to install where torch's TensorBoard writer cannot be imported."""
    try:
        import torch.utils.tensorboard  # noqa: F401
    except ImportError:
        raise ImportError(
            '--tensorboard needs the tensorboard package: pip install tensorboard (or pip install -e ".[tensorboard]")'
        ) from None


def tensorboard_writer(run_dir: Path, step: int) -> Any:
    """A torch SummaryWriter into run_dir/tensorboard that drops events past `step` (a resumed run's, logged
    again), as metrics.jsonl drops its records past the checkpoint."""
    require_tensorboard()
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(run_dir / TENSORBOARD_DIR), purge_step=step + 1 if step else None)


class MetricsLog:
    """Appends records to `path`; `writer` (tensorboard_writer, or None) gets the same numbers."""

    def __init__(self, path: Path, writer: Any = None) -> None:
        self.file = open(path, "a")
        self.writer = writer

    def write(self, record: dict[str, Any]) -> None:
        self.file.write(json.dumps(record) + "\n")
        self.file.flush()
        if self.writer is None or "step" not in record:
            return
        split = record.get("split", "train")
        for key, value in record.items():
            if key != "step" and isinstance(value, (int, float)) and not isinstance(value, bool):
                self.writer.add_scalar(f"{split}/{key}", value, record["step"])
        self.writer.flush()

    def picture(self, tag: str, rgb: np.ndarray, step: int) -> None:
        """An RGB picture [H, W, 3] uint8 (TensorBoard only)."""
        if self.writer is not None:
            self.writer.add_image(tag, rgb, step, dataformats="HWC")
            self.writer.flush()

    def close(self) -> None:
        self.file.close()
        if self.writer is not None:
            self.writer.close()
