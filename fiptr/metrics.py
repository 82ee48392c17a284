"""Evaluation metrics for future instance prediction: vehicle IoU and VPQ, computed exactly as FIERY does.

Both are ratios of sums pooled over every frame of every sample (not means of per-frame ratios); see
`shared/reference/peers.md` §1 and §5. Near and far ranges are the caller's job: feed one
`InstanceMetrics` per range with maps already cropped to it.
"""

from __future__ import annotations

import numpy as np
import torch

Ids = np.ndarray | torch.Tensor

# Above this id, compaction falls back from a bincount lookup table to np.unique (the table would be too big).
_MAX_TABLE_ID = 1 << 20


def _to_numpy(x: Ids, name: str) -> np.ndarray:
    """Return `x` as an int64 numpy array, rejecting non-integer or negative ids."""
    a = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    if not (np.issubdtype(a.dtype, np.integer) or a.dtype == np.bool_):
        raise TypeError(f"{name} must hold integer instance ids, got dtype {a.dtype}")
    a = a.astype(np.int64, copy=False)
    if a.size and a.min() < 0:
        raise ValueError(f"{name} has negative ids (min {a.min()}); 0 is background, instances are > 0")
    return a


def _compact(ids: np.ndarray) -> tuple[np.ndarray, int]:
    """Renumber ids to 0..n-1 keeping their order, so background 0 stays 0 even when absent.

    Args:
        ids: (...) non-negative int64 ids.
    Returns:
        (...) compacted ids and n, the number of distinct ids (background counted).
    """
    max_id = int(ids.max(initial=0))
    if max_id <= _MAX_TABLE_ID:
        present = np.bincount(ids.ravel(), minlength=1) > 0
        present[0] = True
        lut = np.cumsum(present) - 1
        return lut[ids], int(present.sum())
    uniq, inverse = np.unique(np.concatenate([[0], ids.ravel()]), return_inverse=True)
    return inverse[1:].reshape(ids.shape), len(uniq)


class InstanceMetrics:
    """Vehicle IoU and temporally consistent VPQ over [B, T, H, W] instance-id maps (0 = background).

    Usage: `m = InstanceMetrics(); m.update(pred, gt); m.compute()`. Counts are kept per time index so
    that `compute_per_frame()` can report each t; `compute()` pools them. Arithmetic is exact (int64
    counts, float64 IoU sums), so results differ from FIERY's float32 accumulation only at ~1e-7.
    """

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget everything updated so far, including the number of frames T."""
        self._T: int | None = None
        # Per time index t, shape (T,): binary-segmentation counts for IoU ...
        self._seg_tp = np.zeros(0, np.int64)
        self._seg_fp = np.zeros(0, np.int64)
        self._seg_fn = np.zeros(0, np.int64)
        # ... and segment counts plus summed matched IoU for VPQ.
        self._tp = np.zeros(0, np.int64)
        self._fp = np.zeros(0, np.int64)
        self._fn = np.zeros(0, np.int64)
        self._iou_sum = np.zeros(0, np.float64)

    def update(self, pred: Ids, gt: Ids) -> None:
        """Add a batch. Each sample b starts a fresh id memory.

        Args:
            pred: (B, T, H, W) predicted instance ids, consistent over T.
            gt: (B, T, H, W) ground-truth instance ids, consistent over T.
        """
        p, g = _to_numpy(pred, "pred"), _to_numpy(gt, "gt")
        if p.shape != g.shape:
            raise ValueError(f"pred and gt shapes differ: pred {tuple(p.shape)}, gt {tuple(g.shape)}")
        if p.ndim != 4:
            raise ValueError(f"expected [B, T, H, W] id maps, got shape {tuple(p.shape)}")
        T = p.shape[1]
        if self._T is None:
            self._T = T
            for name in ("_seg_tp", "_seg_fp", "_seg_fn", "_tp", "_fp", "_fn", "_iou_sum"):
                setattr(self, name, np.zeros(T, getattr(self, name).dtype))
        elif T != self._T:
            raise ValueError(
                f"every update must have the same T: earlier updates had T={self._T}, "
                f"this one has shape {tuple(p.shape)}"
            )
        for b in range(p.shape[0]):
            self._update_sample(p[b], g[b])

    def _update_sample(self, pred: np.ndarray, gt: np.ndarray) -> None:
        """Score one sample, pred and gt (T, H, W), frame by frame with one id memory."""
        T = pred.shape[0]
        p, n_p = _compact(pred)
        g, n_g = _compact(gt)
        # Joint histogram of (t, gt id, pred id): every count below is read off it.
        t_offset = (np.arange(T, dtype=np.int64) * (n_g * n_p))[:, None, None]
        joint = np.bincount((g * n_p + p + t_offset).ravel(), minlength=T * n_g * n_p)
        inter_all = joint.reshape(T, n_g, n_p)  # (T, n_g, n_p)

        # IoU of the binary segmentation id > 0; row/column 0 is background.
        self._seg_tp += inter_all[:, 1:, 1:].sum(axis=(1, 2))
        self._seg_fp += inter_all[:, 0, 1:].sum(axis=1)
        self._seg_fn += inter_all[:, 1:, 0].sum(axis=1)

        # VPQ. Memory keyed on the gt id: the last pred id matched to it, -1 if never matched. It is
        # not cleared when a gt is missed or absent, so a reappearance under a new id is a switch.
        last_pred = np.full(n_g - 1, -1, np.int64)
        for t in range(T):
            inter = inter_all[t, 1:, 1:]  # (n_g - 1, n_p - 1): vehicle segments only, background not scored
            area_g = inter_all[t, 1:, :].sum(axis=1)  # (n_g - 1,), includes pixels predicted as background
            area_p = inter_all[t, :, 1:].sum(axis=0)  # (n_p - 1,)
            union = area_g[:, None] + area_p[None, :] - inter
            # IoU > 0.5 strictly, tested in integers; it also makes the matches one-to-one.
            gi, pi = np.nonzero(2 * inter > union)
            switch = (last_pred[gi] >= 0) & (last_pred[gi] != pi)
            kept = ~switch
            n_switch = int(switch.sum())
            self._tp[t] += int(kept.sum())
            self._iou_sum[t] += float((inter[gi[kept], pi[kept]] / union[gi[kept], pi[kept]]).sum())
            last_pred[gi] = pi  # updated on a switch too, as FIERY does
            # A switch costs one FN and one FP; every present, unmatched segment costs one too.
            self._fn[t] += n_switch + int((area_g > 0).sum()) - len(gi)
            self._fp[t] += n_switch + int((area_p > 0).sum()) - len(pi)

    @staticmethod
    def _ratios(seg_tp: int, seg_fp: int, seg_fn: int, tp: int, fp: int, fn: int, iou_sum: float) -> dict:
        seg_denom = seg_tp + seg_fp + seg_fn
        return {
            "iou": seg_tp / seg_denom if seg_denom > 0 else 0.0,  # FIERY's absent score
            "vpq": iou_sum / max(tp + fp / 2 + fn / 2, 1.0),
        }

    def compute(self) -> dict[str, float]:
        """Return {"iou": float, "vpq": float}, pooled over every frame and sample updated (0.0 if none)."""
        counts = (self._seg_tp, self._seg_fp, self._seg_fn, self._tp, self._fp, self._fn)
        seg_tp, seg_fp, seg_fn, tp, fp, fn = (int(c.sum()) for c in counts)
        return self._ratios(seg_tp, seg_fp, seg_fn, tp, fp, fn, float(self._iou_sum.sum()))

    def compute_per_frame(self) -> list[dict[str, float]]:
        """Return T dicts {"iou", "vpq"}, one per time index: the counts that frame contributed.

        The VPQ id memory still runs across frames, so frame t's count includes switches against
        matches in frames before t. Empty list before the first update.
        """
        return [
            self._ratios(
                int(self._seg_tp[t]),
                int(self._seg_fp[t]),
                int(self._seg_fn[t]),
                int(self._tp[t]),
                int(self._fp[t]),
                int(self._fn[t]),
                float(self._iou_sum[t]),
            )
            for t in range(self._T or 0)
        ]
