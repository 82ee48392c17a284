"""Pictures of predictions against ground truth: the frames t = 0..T-1 side by side, forward-up."""

from __future__ import annotations

import cv2
import numpy as np

from simdata.show import BACKGROUND, DRIVABLE, forward_up, id_colours


def instance_panel(instance: np.ndarray, drivable: np.ndarray, size_px: int) -> np.ndarray:
    """[H, W] ids over the drivable area -> [size, size, 3] RGB, forward-up."""
    colours = id_colours(int(instance.max()) if instance.size else 0)
    img = np.where(drivable[..., None], DRIVABLE, BACKGROUND).astype(np.uint8)
    fg = instance > 0
    img[fg] = colours[instance[fg]]
    scale = size_px / max(instance.shape)
    return cv2.resize(forward_up(img), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def prediction_strip(gt: np.ndarray, pred: np.ndarray, drivable: np.ndarray, size_px: int = 200) -> np.ndarray:
    """Top row ground truth, bottom row prediction, one column per frame: [2 size + bars, T size, 3] RGB.

    Colours follow the ids, so an instance that keeps its id keeps its colour along the row."""
    return comparison_strip(gt, {"prediction": pred}, drivable, size_px)


def comparison_strip(gt: np.ndarray, preds: dict[str, np.ndarray], drivable: np.ndarray,
                     size_px: int = 200) -> np.ndarray:  # fmt: skip
    """Ground truth, then one row per named prediction ([T, H, W] ids each), one column per frame."""
    rows = []
    for name, maps in (("ground truth", gt), *preds.items()):
        panels = []
        for t, m in enumerate(maps):
            panel = instance_panel(m, drivable, size_px)
            cv2.putText(panel, f"{name} t={t}", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
            panels.append(np.pad(panel, ((0, 0), (0, 2), (0, 0)), constant_values=255))
        rows.append(np.hstack(panels))
    bar = np.full((2, rows[0].shape[1], 3), 255, np.uint8)
    return np.vstack([x for row in rows for x in (row, bar)][:-1])
