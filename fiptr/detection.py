"""3D detection metrics of the box branch (paper Table 6): nuScenes-style mAP and mAVE on the present frame.

Following nuScenes' detection eval: per class, the predictions of all samples sorted by score are greedily
matched to the nearest unmatched ground-truth box of their sample by BEV centre distance, at thresholds of 0.5,
1, 2 and 4 m; precision is interpolated at 101 recall points and AP = mean over recall > 0.1 of
max(precision - 0.1, 0) / 0.9; mAP averages the classes that have ground truth and the four thresholds. The
velocity error of the true positives at 2 m, as a running mean in score order read at the same recall points
from 0.1 to the highest recall reached, is AVE; a class with no true positive gets 1 m/s (nuScenes' cap for
a missing TP metric). mAVE averages the classes.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

THRESHOLDS_M = (0.5, 1.0, 2.0, 4.0)
TP_THRESHOLD_M = 2.0
MIN_RECALL = MIN_PRECISION = 0.1
RECALLS = np.linspace(0.0, 1.0, 101)


class DetectionMetrics:
    """update(pred, gt) per sample; compute() -> {"map", "mave", "ap": {class: {threshold: AP}}}.

    pred: boxes [D, 9] (x, y, z, l, w, h, yaw, vx, vy) in the present ego frame, scores [D], labels [D];
    gt: boxes [G, 9], labels [G].
    """

    def __init__(self, num_classes: int) -> None:
        self.num_classes = num_classes
        self.samples: list[tuple[dict[str, np.ndarray], dict[str, np.ndarray]]] = []

    def update(self, pred: dict[str, np.ndarray], gt: dict[str, np.ndarray]) -> None:
        self.samples.append(({k: np.asarray(v) for k, v in pred.items()}, {k: np.asarray(v) for k, v in gt.items()}))

    def compute(self) -> dict:
        ap: dict[int, dict[float, float]] = defaultdict(dict)
        ave: dict[int, float] = {}
        for c in range(self.num_classes):
            n_gt = sum(int((g["labels"] == c).sum()) for _, g in self.samples)
            if n_gt == 0:
                continue
            for th in THRESHOLDS_M:
                tp, _, vel_err = self._match(c, th)
                ap[c][th] = average_precision(tp, n_gt)
                if th == TP_THRESHOLD_M:
                    ave[c] = average_velocity_error(tp, vel_err, n_gt)
        aps = [v for per_class in ap.values() for v in per_class.values()]
        return {
            "map": float(np.mean(aps)) if aps else 0.0,
            "mave": float(np.mean(list(ave.values()))) if ave else 1.0,
            "ap": {int(c): {str(th): v for th, v in per_class.items()} for c, per_class in ap.items()},
        }

    def _match(self, c: int, threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Greedy matching of class c over all samples in decreasing score: tp [D] bool, scores [D], velocity
        errors [D] (NaN for false positives), in score order."""
        entries: list[tuple[float, int, int]] = []  # (score, sample, pred index)
        for s, (p, _) in enumerate(self.samples):
            entries += [(float(p["scores"][i]), s, int(i)) for i in np.nonzero(p["labels"] == c)[0]]
        entries.sort(key=lambda e: -e[0])
        taken = [np.zeros(int((g["labels"] == c).sum()), dtype=bool) for _, g in self.samples]
        tp = np.zeros(len(entries), dtype=bool)
        err = np.full(len(entries), np.nan)
        for k, (_, sample, i) in enumerate(entries):
            p, g = self.samples[sample]
            gt_boxes = g["boxes"][g["labels"] == c]
            if len(gt_boxes) == 0:
                continue
            dist = np.linalg.norm(gt_boxes[:, :2] - p["boxes"][i, :2], axis=-1)
            dist[taken[sample]] = np.inf
            j = int(np.argmin(dist).item())
            if dist[j] < threshold:
                taken[sample][j] = True
                tp[k] = True
                err[k] = float(np.linalg.norm(gt_boxes[j, 7:9] - p["boxes"][i, 7:9]))
        return tp, np.array([e[0] for e in entries]), err


def _precision_recall(tp: np.ndarray, n_gt: int) -> tuple[np.ndarray, np.ndarray]:
    ctp = np.cumsum(tp)
    return ctp / np.arange(1, len(tp) + 1), ctp / n_gt


def average_precision(tp: np.ndarray, n_gt: int) -> float:
    """nuScenes' AP of one class and threshold: tp [D] in decreasing score order, n_gt ground-truth boxes."""
    if len(tp) == 0 or not tp.any():
        return 0.0
    precision, recall = _precision_recall(tp, n_gt)
    prec = np.interp(RECALLS, recall, precision, right=0.0)
    prec = prec[round(100 * MIN_RECALL) + 1 :] - MIN_PRECISION
    return float(np.mean(np.clip(prec, 0.0, None)) / (1.0 - MIN_PRECISION))


def average_velocity_error(tp: np.ndarray, vel_err: np.ndarray, n_gt: int) -> float:
    """nuScenes' AVE: the running mean of the TPs' velocity errors read at recall 0.1 .. the highest reached."""
    if not tp.any():
        return 1.0
    _, recall = _precision_recall(tp, n_gt)
    running = np.cumsum(np.where(tp, vel_err, 0.0)) / np.maximum(np.cumsum(tp), 1)
    keep = tp  # the curve is defined at the true positives
    curve = np.interp(RECALLS, recall[keep], running[keep], right=np.nan)
    first, last = round(100 * MIN_RECALL) + 1, int(np.floor(recall[-1] * 100))
    if last < first:
        return 1.0
    return float(np.nanmean(curve[first : last + 1]))
