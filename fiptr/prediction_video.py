"""`fiptr eval --video OUT.mp4 --episode N`: an episode window by window (one video frame per present frame),
ground truth beside the prediction, each with its future frames t = 1..4 faded over the present, and the
window's VPQ, overall and per frame, in the caption. Any predictor: a checkpoint (FipTR, the dense baseline) or
a reference predictor.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from fiptr.evaluate import RangeMetrics
from simdata.dataset import SimBEVDataset
from simdata.show import draw_instances
from simdata.storage import DatasetError
from simdata.video import track_colours, write_video

UNMATCHED = np.array([255, 255, 255], dtype=np.uint8)  # a predicted instance that overlaps no true one


def prediction_colours(gt: np.ndarray, pred: np.ndarray, gt_colours: np.ndarray) -> np.ndarray:
    """[max pred id + 1, 3]: each predicted id in the colour of the true id it shares the most cells with over
    the window's frames (gt, pred: [T, H, W] ids), white where it shares none, so a wrong forecast shows as a
    colour that leaves its true instance."""
    table = np.tile(UNMATCHED, (int(pred.max()) + 1, 1))
    table[0] = 0
    both = (gt > 0) & (pred > 0)
    pairs, counts = np.unique(np.stack([pred[both], gt[both]]), axis=1, return_counts=True)
    for p in np.unique(pairs[0]):
        mine = pairs[0] == p
        table[p] = gt_colours[pairs[1][mine][np.argmax(counts[mine])]]
    return table


def window_picture(sample: dict[str, Any], pred: np.ndarray, grid: Any, caption: list[str],
                   size_px: int = 360) -> np.ndarray:  # fmt: skip
    """Ground truth (with its boxes) beside the prediction, a caption above; [*, 2 size + 4, 3] RGB uint8."""
    gt = np.asarray(sample["instance"])
    colours = track_colours(np.asarray(sample["track_ids"]))
    truth = draw_instances(sample, grid, size_px, colours)
    predicted = {"instance": pred, "drivable": sample["drivable"], "boxes": np.zeros((0, 9))}
    guess = draw_instances(predicted, grid, size_px, prediction_colours(gt, pred, colours))
    for panel, name in ((truth, "ground truth"), (guess, "prediction")):
        cv2.putText(panel, name, (4, size_px - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    pic = np.hstack([truth, np.full((size_px, 4, 3), 255, np.uint8), guess])
    bar = np.full((18 * len(caption) + 6, pic.shape[1], 3), 255, np.uint8)
    for i, line in enumerate(caption):
        cv2.putText(bar, line, (6, 16 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, pic])


def episode_windows(dataset: SimBEVDataset, episode: int) -> list[int]:
    """The sample indices of `episode` (its manifest index) in the dataset's split, in time order."""
    found = [i for i in range(len(dataset)) if dataset.window(i)[0]["index"] == episode]
    if not found:
        have = sorted({r["index"] for r in dataset.records})
        raise DatasetError(f"--episode {episode}: not in the {dataset.split} split of {dataset.root} (its episodes: "
                           f"{', '.join(map(str, have))})")  # fmt: skip
    return found


def prediction_pictures(predict: Callable[[dict[str, Any]], np.ndarray], dataset: SimBEVDataset, episode: int,
                        name: str, *, progress: bool = True) -> Iterator[np.ndarray]:  # fmt: skip
    """One picture per window of `episode`; predict(sample) -> [T, H, W] instance ids."""
    for i in tqdm(episode_windows(dataset, episode), desc="video", unit="frame", disable=not progress):
        tensors = dataset[i]
        sample = {k: v.numpy() for k, v in tensors.items()}
        pred = np.asarray(predict(tensors))
        metrics = RangeMetrics(dataset.grid)
        metrics.update(pred[None], sample["instance"][None])
        scores = metrics.compute()
        record, present = dataset.window(i)
        per_frame = " ".join(f"{100 * f['vpq_near']:.0f}" for f in scores["per_frame"].values())
        caption = [
            f"{name}: {dataset.split} episode {episode} ({record['scenario']}), present frame {present}",
            f"VPQ near {100 * scores['vpq_near']:.1f} far {100 * scores['vpq_far']:.1f}; near per frame t=0.. "
            f"{per_frame}",
        ]
        yield window_picture(sample, pred, dataset.grid, caption)


def write_prediction_video(predict: Callable[[dict[str, Any]], np.ndarray], dataset: SimBEVDataset, episode: int,
                           out: Path, name: str, *, fps: float = 1.0, progress: bool = True) -> Path:  # fmt: skip
    """The video of `predict` on `episode`; returns the file written (a GIF where MP4 cannot be encoded)."""
    return write_video(out, prediction_pictures(predict, dataset, episode, name, progress=progress), fps)
