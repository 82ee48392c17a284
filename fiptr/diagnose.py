"""`fiptr diagnose`: why a model scores what it scores, per frame and range (near 30 m, far 100 m).

What became of every ground-truth instance: matched (IoU > 0.5, VPQ's test; `switched` counts the matches under
another id than the instance's earlier match, which VPQ scores as errors), or else the first that applies of
- merged: one predicted instance covers at least half of it and at least half of another ground-truth instance;
- fragmented: two or more predicted instances cover at least a fifth of it each, and half of it together;
- poor overlap: predicted foreground covers at least half of it, but no instance fits it (too large, shifted);
- under threshold: less than half of it is predicted foreground, but the model's foreground probability exceeds
  LOW_PROBABILITY on at least half of it (a mask is there; the threshold cuts it);
- missed: nothing there.
Beside it: the false positives (predicted instances that match no ground truth) by area; the scores (mean
foreground probability) of matched and unmatched predicted instances; for a model with a box branch (its
instance q + 1 is query q, as FipTR's inference numbers them) the class scores of all queries and of the queries
whose instance matched at t = 0, the matched queries' box centre error, and detection mAP; VPQ over a sweep of
mask thresholds, with the one the split prefers; and which cars are lost, by their speed at t = 0
(fiptr.diagnose_speed). `diagnose_predictor` does the same for a reference predictor.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from fiptr.diagnose_speed import SpeedBreakdown, present_speeds
from fiptr.evaluate import RANGES_M, RangeMetrics

OUTCOMES = ("matched", "merged", "fragmented", "poor_overlap", "under_threshold", "missed")
FP_AREA_EDGES_M2 = (4.0, 16.0, 64.0)  # false positives binned < 4, 4-16, 16-64, >= 64 m² (a car is ~9 m²)
SCORE_BINS = 10  # histograms over [0, 1]
THRESHOLDS = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6)
LOW_PROBABILITY = 0.1


def frame_breakdown(pred: np.ndarray, gt: np.ndarray, prob: np.ndarray) -> dict[str, Any]:
    """One frame of one range: pred, gt [H, W] instance ids (0 background), prob [H, W] foreground probability.

    Returns "outcome" {gt id: one of OUTCOMES}, "match" {gt id: pred id} for the matched ones, "fp" {pred id:
    cells} of the predicted instances that match nothing, and "score" {pred id: mean prob over its cells}.
    """
    g_ids, g_inv = np.unique(gt, return_inverse=True)
    p_ids, p_inv = np.unique(pred, return_inverse=True)
    g_inv, p_inv = g_inv.reshape(-1), p_inv.reshape(-1)
    joint = np.bincount(g_inv * len(p_ids) + p_inv, minlength=len(g_ids) * len(p_ids)).reshape(len(g_ids), -1)
    gs, ps = g_ids > 0, p_ids > 0
    inter = joint[gs][:, ps]  # (G, P) cells in common
    area_g, area_p = joint[gs].sum(1), joint[:, ps].sum(0)  # (G,), (P,)
    union = area_g[:, None] + area_p[None, :] - inter
    matched = 2 * inter > union  # IoU > 0.5 in integers; one-to-one by construction
    cover = inter / np.maximum(area_g[:, None], 1)  # (G, P) share of each gt covered by each pred
    likely = np.bincount(g_inv, weights=(prob.reshape(-1) > LOW_PROBABILITY), minlength=len(g_ids))[gs] / area_g
    prob_sum = np.bincount(p_inv, weights=prob.reshape(-1), minlength=len(p_ids))[ps]

    outcome, match = {}, {}
    for i, g in enumerate(g_ids[gs].tolist()):
        if matched[i].any():
            outcome[g], match[g] = "matched", int(p_ids[ps][matched[i].argmax()])
            continue
        best = int(cover[i].argmax()) if cover.shape[1] else -1
        if best >= 0 and cover[i, best] >= 0.5 and (np.delete(cover[:, best], i) >= 0.5).any():
            outcome[g] = "merged"
        elif (cover[i] >= 0.2).sum() >= 2 and cover[i].sum() >= 0.5:
            outcome[g] = "fragmented"
        elif cover[i].sum() >= 0.5:
            outcome[g] = "poor_overlap"
        elif likely[i] >= 0.5:
            outcome[g] = "under_threshold"
        else:
            outcome[g] = "missed"
    preds = p_ids[ps].tolist()
    unmatched = ~matched.any(0)
    fp = {p: int(area_p[j]) for j, p in enumerate(preds) if unmatched[j]}
    score = {p: float(prob_sum[j] / max(area_p[j], 1)) for j, p in enumerate(preds)}
    return {"outcome": outcome, "match": match, "fp": fp, "score": score}


def _histogram(values: list[float]) -> list[int]:
    return np.histogram(np.clip(values, 0, 1), bins=SCORE_BINS, range=(0.0, 1.0))[0].tolist()


class Diagnosis:
    """Accumulates `frame_breakdown` over samples: update(pred, gt, prob, sample extras), then compute()."""

    def __init__(self, grid: Any, frames: int) -> None:
        self.crops = {name: grid.centred_slices(extent) for name, extent in RANGES_M.items()}
        self.cell_m2 = grid.resolution_m**2
        self.frames = frames
        zeros = {o: 0 for o in (*OUTCOMES, "switched")}
        self.counts = {r: [dict(zeros) for _ in range(frames)] for r in self.crops}
        self.fp_area = {r: [[0] * (len(FP_AREA_EDGES_M2) + 1) for _ in range(frames)] for r in self.crops}
        self.scores: dict[str, dict[str, list[float]]] = {r: {"matched": [], "unmatched": []} for r in self.crops}
        self.query_scores: dict[str, list[float]] = {"all": [], "matched": []}
        self.centre_errors_m: list[float] = []
        self.by_speed = SpeedBreakdown(list(self.crops), frames)
        self.samples = 0

    def update(self, pred: np.ndarray, gt: np.ndarray, prob: np.ndarray, *, gt_boxes: np.ndarray | None = None,
               gt_ids: np.ndarray | None = None, query_scores: np.ndarray | None = None,
               boxes: np.ndarray | None = None) -> None:  # fmt: skip
        """One sample: pred, gt [T, H, W] ids, prob [T, H, W]; the ground truth's present boxes [G, 9] and their ids
        [G] (for the breakdown by speed, and the box centre error); for a model with a box branch also the class
        scores of its queries [Q] and their decoded boxes [Q, 9]."""
        self.samples += 1
        speeds = present_speeds(gt_boxes, gt_ids) if gt_boxes is not None and gt_ids is not None else None
        for name, (rows, cols) in self.crops.items():
            last: dict[int, int] = {}  # gt id -> the pred id it last matched (VPQ's id memory)
            for t in range(self.frames):
                b = frame_breakdown(pred[t, rows, cols], gt[t, rows, cols], prob[t, rows, cols])
                counts = self.counts[name][t]
                for o in b["outcome"].values():
                    counts[o] += 1
                for g, p in b["match"].items():
                    counts["switched"] += int(last.get(g, p) != p)
                    last[g] = p
                if speeds is not None:
                    self.by_speed.update_frame(name, t, b["outcome"], speeds)
                    if t == 0:
                        in_range = np.zeros(gt.shape[1:], bool)
                        in_range[rows, cols] = True
                        self.by_speed.follow(name, b["match"], pred[-1], gt[-1], in_range, speeds)
                for area in b["fp"].values():
                    self.fp_area[name][t][int(np.searchsorted(FP_AREA_EDGES_M2, area * self.cell_m2, "right"))] += 1
                matched_preds = set(b["match"].values())
                for p, s in b["score"].items():
                    self.scores[name]["matched" if p in matched_preds else "unmatched"].append(s)
                if name == "far" and t == 0 and query_scores is not None:
                    self._update_queries(b["match"], query_scores, boxes, gt_boxes, gt_ids)

    def _update_queries(self, match: dict[int, int], query_scores: np.ndarray, boxes: np.ndarray | None,
                        gt_boxes: np.ndarray | None, gt_ids: np.ndarray | None) -> None:  # fmt: skip
        self.query_scores["all"] += query_scores.tolist()
        for g, p in match.items():
            q = p - 1  # the query whose instance it is
            self.query_scores["matched"].append(float(query_scores[q]))
            if boxes is not None and gt_boxes is not None and gt_ids is not None:
                k = np.nonzero(gt_ids == g)[0]
                if len(k):
                    self.centre_errors_m.append(float(np.linalg.norm(boxes[q, :2] - gt_boxes[k[0], :2])))

    def compute(self) -> dict[str, Any]:
        out: dict[str, Any] = {"samples": self.samples, "outcomes": {}, "false_positives_by_area_m2": {}}
        edges = ("<" + str(FP_AREA_EDGES_M2[0]),) + tuple(
            f"{a:g}-{b:g}" for a, b in zip(FP_AREA_EDGES_M2, FP_AREA_EDGES_M2[1:])
        ) + (f">={FP_AREA_EDGES_M2[-1]:g}",)  # fmt: skip
        for name in self.crops:
            out["outcomes"][name] = {str(t): dict(c, instances=sum(c[o] for o in OUTCOMES))
                                     for t, c in enumerate(self.counts[name])}  # fmt: skip
            out["false_positives_by_area_m2"][name] = {str(t): dict(zip(edges, bins))
                                                       for t, bins in enumerate(self.fp_area[name])}  # fmt: skip
        out.update(self.by_speed.compute())
        out["instance_scores"] = {name: {k: _histogram(v) for k, v in s.items()} for name, s in self.scores.items()}
        out["score_bins"] = np.linspace(0, 1, SCORE_BINS + 1).round(3).tolist()
        if self.query_scores["all"]:
            out["query_scores"] = {k: _histogram(v) for k, v in self.query_scores.items()}
            e = np.array(self.centre_errors_m)
            out["centre_error_m"] = (
                {"matched": len(e), "median": float(np.median(e)), "mean": float(e.mean()),
                 "p90": float(np.percentile(e, 90)), "under_1m": float((e < 1).mean())}
                if len(e) else {"matched": 0}
            )  # fmt: skip
        return out


@torch.no_grad()
def diagnose_model(model: Any, dataset: Any, *, threshold: float, device: str = "cpu", batch_size: int = 4,
                   limit: int | None = None, amp: bool = False, progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """The whole diagnosis of a model (an InstancePredictionModel) on (the first `limit` samples of) a split."""
    from torch.utils.data import DataLoader, Subset

    from fiptr.detection import DetectionMetrics
    from fiptr.model.box_coder import decode_boxes
    from fiptr.model.inference import decode_detections
    from simdata.config import CLASSES
    from simdata.dataset import collate

    model.eval()
    dev = torch.device(device)
    subset = dataset if limit is None else Subset(dataset, range(min(limit, len(dataset))))
    loader = DataLoader(subset, batch_size=batch_size, collate_fn=collate, generator=torch.Generator())
    diagnosis: Diagnosis | None = None
    sweep_at = sorted({*THRESHOLDS, threshold}) if model.thresholded else [threshold]
    sweep = {th: RangeMetrics(dataset.grid) for th in sweep_at}
    detection = DetectionMetrics(len(CLASSES))
    for batch in tqdm(loader, desc="diagnose", unit="batch", disable=not progress, dynamic_ncols=True):
        batch = {k: [x.to(dev) for x in v] if isinstance(v, list) else v.to(dev) for k, v in batch.items()}
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
            out = model(batch)
        gt = batch["instance"].cpu().numpy()
        preds = {th: model.instances(out, th).cpu().numpy() for th in sweep}
        for th, metrics in sweep.items():
            metrics.update(preds[th], gt)
        pred = preds[threshold]
        prob = model.foreground_probability(out).cpu().numpy()
        diagnosis = diagnosis or Diagnosis(dataset.grid, gt.shape[1])
        has_boxes = "pred_boxes" in out
        if has_boxes:
            scores = out["pred_logits"].float().sigmoid().amax(-1).cpu().numpy()  # (B, Q)
            boxes = decode_boxes(out["pred_boxes"].float()).cpu().numpy()  # (B, Q, 9)
            for b, det in enumerate(decode_detections(out["pred_logits"], out["pred_boxes"])):
                truth = {"boxes": batch["boxes"][b].cpu().numpy(), "labels": batch["labels"][b].cpu().numpy()}
                detection.update({k: det[k].cpu().numpy() for k in ("boxes", "scores", "labels")}, truth)
        for b in range(len(gt)):
            extras = {"query_scores": scores[b], "boxes": boxes[b]} if has_boxes else {}
            diagnosis.update(pred[b], gt[b], prob[b], gt_boxes=batch["boxes"][b].cpu().numpy(),
                             gt_ids=batch["instance_ids"][b].cpu().numpy(), **extras)  # fmt: skip
    swept = {th: m.compute() for th, m in sweep.items()}
    result = _finish(diagnosis, swept[threshold])
    if model.thresholded:  # a post-processed model (the dense baseline) has no mask threshold to sweep
        result["threshold"] = threshold
        result["threshold_sweep"] = {f"{th:g}": {k: v for k, v in m.items() if k != "per_frame"}
                                     for th, m in swept.items()}  # fmt: skip
        result["preferred_threshold"] = max(swept, key=lambda th: sum(swept[th][f"vpq_{r}"] for r in RANGES_M))
    if "query_scores" in result:
        result["detection"] = detection.compute()
    return result


def diagnose_predictor(predict: Callable[[dict[str, Any]], np.ndarray], dataset: Any, *, limit: int | None = None,
                       progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """The diagnosis of a reference predictor (fiptr.baselines.reference: predict(sample) -> ids [T, H, W]) on (the
    first `limit` samples of) a split: its instances are its own, so their "probability" is their footprint."""
    n = len(dataset) if limit is None else min(limit, len(dataset))
    diagnosis: Diagnosis | None = None
    metrics = RangeMetrics(dataset.grid)
    for i in tqdm(range(n), desc="diagnose", unit="sample", disable=not progress, dynamic_ncols=True):
        sample = dataset[i]
        gt = np.asarray(sample["instance"])
        pred = predict(sample)
        metrics.update(pred[None], gt[None])
        diagnosis = diagnosis or Diagnosis(dataset.grid, gt.shape[0])
        diagnosis.update(pred, gt, (pred > 0).astype(np.float64), gt_boxes=np.asarray(sample["boxes"]),
                         gt_ids=np.asarray(sample["instance_ids"]))  # fmt: skip
    return _finish(diagnosis, metrics.compute())


def _finish(diagnosis: Diagnosis | None, scores: dict[str, Any]) -> dict[str, Any]:
    """The diagnosis's result with the split's scores (RangeMetrics.compute) beside it."""
    if diagnosis is None:
        raise ValueError("nothing to diagnose: the split has no samples")
    return {**diagnosis.compute(), "scores": {k: v for k, v in scores.items() if k != "samples"}}
