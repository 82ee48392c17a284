"""Scoring predictions over a split: IoU and VPQ in the near (30 m) and far (100 m) ranges, per frame and per
scenario too."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tqdm import tqdm

from fiptr.metrics import InstanceMetrics
from simdata.dataset import collate, to_device
from simdata.geometry import BEVGrid

if TYPE_CHECKING:
    from pathlib import Path

    from fiptr.checkpoint import Checkpoint
    from fiptr.model.family import InstancePredictionModel

RANGES_M = {"near": 30.0, "far": 100.0}


class RangeMetrics:
    """One InstanceMetrics per range, each fed with the centred crop (after prediction, as FIERY does)."""

    def __init__(self, grid: BEVGrid) -> None:
        self.crops = {name: grid.centred_slices(extent) for name, extent in RANGES_M.items()}
        self.metrics = {name: InstanceMetrics() for name in RANGES_M}
        self.samples = 0

    def update(self, pred: np.ndarray, gt: np.ndarray) -> None:
        """pred, gt: instance ids [B, T, H, W]."""
        for name, (rows, cols) in self.crops.items():
            self.metrics[name].update(pred[..., rows, cols], gt[..., rows, cols])
        self.samples += int(pred.shape[0])

    def compute(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, m in self.metrics.items():
            for key, value in m.compute().items():
                out[f"{key}_{name}"] = value
        per_frame: dict[str, dict[str, float]] = {}
        for name, m in self.metrics.items():
            for t, frame in enumerate(m.compute_per_frame()):
                for key, value in frame.items():
                    per_frame.setdefault(str(t), {})[f"{key}_{name}"] = value
        out["per_frame"] = per_frame
        out["samples"] = self.samples
        return out


class SplitMetrics:
    """RangeMetrics over a split, and one per scenario of its samples: `per_scenario` in the result, pooled over
    each scenario's samples like the whole split's (without the per-frame values), where does each method fail."""

    def __init__(self, grid: BEVGrid) -> None:
        self.grid = grid
        self.split = RangeMetrics(grid)
        self.scenarios: dict[str, RangeMetrics] = {}

    def update(self, pred: np.ndarray, gt: np.ndarray, scenarios: Sequence[str] | None = None) -> None:
        """pred, gt: instance ids [B, T, H, W]; scenarios: the B samples' scenarios, if known."""
        self.split.update(pred, gt)
        for b, name in enumerate(scenarios or ()):
            self.scenarios.setdefault(name, RangeMetrics(self.grid)).update(pred[b : b + 1], gt[b : b + 1])

    def compute(self) -> dict[str, Any]:
        out = self.split.compute()
        if self.scenarios:
            out["per_scenario"] = {name: {k: v for k, v in m.compute().items() if k != "per_frame"}
                                   for name, m in sorted(self.scenarios.items())}  # fmt: skip
        return out


def scenarios_of(dataset: Any, count: int | None = None) -> list[str] | None:
    """The scenario of each of the first `count` (default: all) samples of a WindowDataset; None for any other
    iterable of samples, whose scenarios are not known."""
    from simdata.dataset import WindowDataset

    if not isinstance(dataset, WindowDataset):
        return None
    return [dataset.scenario(i) for i in range(len(dataset) if count is None else count)]


def evaluate(
    samples: Any, predict: Callable[[dict[str, Any]], np.ndarray], grid: BEVGrid, *, progress: bool = True
) -> dict[str, Any]:
    """Run `predict` on every sample of an iterable of unbatched samples and score it against `instance` (per
    scenario too when `samples` is a dataset)."""
    metrics = SplitMetrics(grid)
    scenarios = scenarios_of(samples)
    for i, sample in enumerate(tqdm(samples, desc="eval", unit="sample", disable=not progress, dynamic_ncols=True)):
        gt = np.asarray(sample["instance"])
        metrics.update(predict(sample)[None], gt[None], None if scenarios is None else scenarios[i : i + 1])
    return metrics.compute()


@torch.no_grad()
def evaluate_model(
    model: InstancePredictionModel,
    dataset: Any,
    *,
    device: torch.device | str = "cpu",
    threshold: float = 0.3,
    batch_size: int = 4,
    limit: int | None = None,
    amp: bool = False,
    progress: bool = True,
    loss_fn: Callable[[dict[str, Any], dict[str, Any]], dict[str, torch.Tensor]] | None = None,
) -> dict[str, Any]:
    """Score a model (FipTR or the dense baseline: its `instances` method gives the ids) on (the first `limit`
    samples of) a SimBEVDataset, batched.

    With `loss_fn(outputs, batch) -> {"loss": total, term: value, ...}` (the training criterion), the result also
    holds "losses": each key's mean over the batches, weighted by their sizes, so a validation loss sits beside the
    training loss in metrics.jsonl.
    """
    from torch.utils.data import DataLoader, Subset

    from fiptr.detection import DetectionMetrics
    from fiptr.model.inference import decode_detections
    from simdata.config import CLASSES

    was_training = model.training
    model.eval()
    dev = torch.device(device)
    count = len(dataset) if limit is None else min(limit, len(dataset))
    subset = dataset if limit is None else Subset(dataset, range(count))
    scenarios = scenarios_of(dataset, count)
    # its own generator: iterating a DataLoader draws a seed, which must not come from the training RNG
    loader = DataLoader(subset, batch_size=batch_size, collate_fn=collate, generator=torch.Generator())
    metrics = SplitMetrics(dataset.grid)
    done = 0  # samples scored so far: the loader keeps the dataset's order
    detection = DetectionMetrics(len(CLASSES))
    has_boxes = False
    loss_sums: dict[str, float] = {}
    for batch in tqdm(loader, desc="eval", unit="batch", disable=not progress, dynamic_ncols=True):
        batch = to_device(batch, dev)
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
            out = model(batch)
        pred = model.instances(out, threshold)
        n = len(batch["instance"])
        if loss_fn is not None:
            for key, value in loss_fn(out, batch).items():
                loss_sums[key] = loss_sums.get(key, 0.0) + float(value) * n
        metrics.update(pred.cpu().numpy(), batch["instance"].cpu().numpy(),
                       None if scenarios is None else scenarios[done : done + n])  # fmt: skip
        done += n
        if "pred_boxes" in out:  # FipTR's box branch: every query is a detection
            has_boxes = True
            found = decode_detections(out["pred_logits"], out["pred_boxes"])
            for b, det in enumerate(found):
                gt = {"boxes": batch["boxes"][b].cpu().numpy(), "labels": batch["labels"][b].cpu().numpy()}
                detection.update({k: det[k].cpu().numpy() for k in ("boxes", "scores", "labels")}, gt)
    model.train(was_training)
    result = metrics.compute()
    if has_boxes:
        result["detection"] = detection.compute()
    if loss_fn is not None:
        result["losses"] = {key: total / max(done, 1) for key, total in loss_sums.items()}
    return result


def evaluate_checkpoint(ckpt: Checkpoint, dataset: Any, out: Path, *, device: str = "cpu", pictures: int = 3,
                        progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """`fiptr eval --checkpoint`: a checkpoint's scores on a split, in the precision it trained in, written to the
    JSON `out` with `pictures` prediction PNGs beside it; returns what was written."""
    from simdata.storage import write_json_atomic

    model, threshold = ckpt.model(device), ckpt.run.model.mask_threshold
    amp = trained_precision(ckpt, device)
    result = evaluate_model(model, dataset, device=device, threshold=threshold, amp=amp, progress=progress)
    draw_predictions(model, dataset, out, pictures, device, threshold)
    result = {**result, "predictor": str(ckpt.path), "data": str(dataset.root), "split": dataset.split}
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out, result)
    return result


def trained_precision(ckpt: Checkpoint, device: str) -> bool:
    """Whether the checkpoint's run trained in bf16 (so it is evaluated the same way)."""
    from fiptr.precision import uses_bf16

    return ckpt.bf16 if ckpt.bf16 is not None else uses_bf16(ckpt.run.train.amp, device)


def model_predictor(model: InstancePredictionModel, device: str, threshold: float,
                    amp: bool = False) -> Callable[[dict[str, Any]], np.ndarray]:  # fmt: skip
    """predict(sample) -> instance ids [T, H, W] of one unbatched sample, as `evaluate` takes it."""
    model.eval()

    @torch.no_grad()
    def predict(sample: dict[str, Any]) -> np.ndarray:
        batch = to_device(collate([sample]), device)
        with torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=amp):
            out = model(batch)
        return model.instances(out, threshold)[0].cpu().numpy()

    return predict


def draw_predictions(model: InstancePredictionModel, dataset: Any, out: Path, count: int, device: str,
                     threshold: float) -> None:  # fmt: skip
    """PNGs beside `out` of `count` evenly spaced samples: ground truth above prediction, t = 0..4 across."""
    from fiptr.pictures import prediction_strip
    from simdata.show import write_png

    predict = model_predictor(model, device, threshold)
    for k in range(count):
        i = k * len(dataset) // max(count, 1)
        sample = dataset[i]
        strip = prediction_strip(sample["instance"].numpy(), predict(sample), sample["drivable"].numpy())
        write_png(out.with_name(f"{out.stem}_sample{i}.png"), strip)


def format_scores(name: str, r: dict[str, Any]) -> str:
    """One line of a result's IoU and VPQ, near and far; a line per scenario below it where it has two or more."""
    by_scenario = r.get("per_scenario", {})
    rows = [(name, r), *(by_scenario.items() if len(by_scenario) > 1 else ())]
    return "\n".join(
        f"{label:>18}: IoU near {100 * s['iou_near']:5.1f} far {100 * s['iou_far']:5.1f} | "
        f"VPQ near {100 * s['vpq_near']:5.1f} far {100 * s['vpq_far']:5.1f}  ({s['samples']} samples)"
        for label, s in rows
    )
