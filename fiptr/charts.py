"""Small charts drawn with OpenCV (which the project has anyway): panels with stacked bars or lines, for the
diagnosis picture and the learning curves."""

from __future__ import annotations

import cv2
import numpy as np

SIZE = (300, 230)  # (width, height) of one panel
# RGB: four of matplotlib's tab10 first (the pictures of up to four series keep them), then its others
SERIES = ((31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (255, 127, 14), (140, 86, 75),
          (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207))  # fmt: skip
FONT = cv2.FONT_HERSHEY_SIMPLEX
BOX = (38, 24, SIZE[0] - 8, SIZE[1] - 34)  # plot area (x0, y0, x1, y1) inside a panel


def panel(title: str) -> np.ndarray:
    """An empty panel of SIZE with its title and the frame of its plot area."""
    img = np.full((SIZE[1], SIZE[0], 3), 255, np.uint8)
    cv2.putText(img, title, (6, 15), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
    x0, y0, x1, y1 = BOX
    cv2.rectangle(img, (x0, y0), (x1, y1), (200, 200, 200), 1)
    return img


def _y_axis(img: np.ndarray, top: float, bottom: float = 0.0) -> None:
    _, y0, _, y1 = BOX
    for k in range(5):
        v = bottom + (top - bottom) * k / 4
        y = int(y1 - (y1 - y0) * k / 4)
        cv2.putText(img, f"{v:.3g}", (2, y + 4), FONT, 0.3, (90, 90, 90), 1, cv2.LINE_AA)


def stacked_bars(title: str, columns: list[str], stacks: list[list[float]], colours: list[tuple[int, ...]],
                 top: float, notes: list[str] | None = None,
                 legend: list[str] | None = None) -> np.ndarray:  # fmt: skip
    """One bar per column, stacks[column] the heights of its parts (bottom first) on a 0..top axis; `notes` go
    under the columns (a newline makes a second line), `legend` names the parts."""
    img = panel(title)
    x0, y0, x1, y1 = BOX
    _y_axis(img, top)
    width = (x1 - x0) / max(len(columns), 1)
    for i, (name, parts) in enumerate(zip(columns, stacks)):
        left, right, base = int(x0 + width * (i + 0.15)), int(x0 + width * (i + 0.85)), 0.0
        for value, colour in zip(parts, colours):
            ya, yb = (int(y1 - (y1 - y0) * min(v / max(top, 1e-9), 1)) for v in (base, base + value))
            cv2.rectangle(img, (left, yb), (right, ya), tuple(int(c) for c in colour), -1)
            base += value
        cv2.putText(img, name, (left, y1 + 13), FONT, 0.33, (60, 60, 60), 1, cv2.LINE_AA)
        for k, line in enumerate(notes[i].split("\n") if notes else []):
            cv2.putText(img, line, (left, y1 + 22 + 8 * k), FONT, 0.26, (60, 60, 60), 1, cv2.LINE_AA)
    for k, (name, colour) in enumerate(zip(legend or [], colours)):
        cv2.rectangle(img, (x0 + 6, y0 + 6 + 12 * k), (x0 + 14, y0 + 14 + 12 * k), tuple(int(c) for c in colour), -1)
        cv2.putText(img, name, (x0 + 18, y0 + 14 + 12 * k), FONT, 0.3, (60, 60, 60), 1, cv2.LINE_AA)
    return img


def lines(title: str, series: dict[str, tuple[list[float], list[float]]], top: float,
          marks: dict[str, float] | None = None, ticks: list[float] | None = None,
          bottom: float = 0.0) -> np.ndarray:  # fmt: skip
    """Lines of (xs, ys) on bottom..top, with a legend, x ticks (default: the first series' xs) and vertical marks
    named by `marks`."""
    img = panel(title)
    x0, y0, x1, y1 = BOX
    _y_axis(img, top, bottom)
    # a NaN (a diverged run's loss, a validation without one) has no place on the axis: its point is left out
    series = {name: _finite(sx, ys) for name, (sx, ys) in series.items()}
    xs = ticks if ticks is not None else next(iter(series.values()), ([], []))[0]
    # the x axis spans the lines, the ticks and the marks; one x alone (a single validation) gets a unit width
    every = [x for sx, _ in series.values() for x in sx] + list(ticks or []) + list((marks or {}).values()) or [0.0]
    lo, hi = min(every), max(every)
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5

    def px(x: float) -> int:
        return int(x0 + (x1 - x0) * (x - lo) / (hi - lo))

    for x in xs:
        cv2.putText(img, f"{x:g}", (px(x) - 8, y1 + 13), FONT, 0.28, (90, 90, 90), 1, cv2.LINE_AA)
    for k, (name, x) in enumerate((marks or {}).items()):
        cv2.line(img, (px(x), y0), (px(x), y1), (160, 160, 160), 1)
        cv2.putText(img, name, (px(x) + 2, y0 + 12 + 11 * k), FONT, 0.3, (90, 90, 90), 1, cv2.LINE_AA)
    for k, (name, (sx, ys)) in enumerate(series.items()):
        colour = SERIES[k % len(SERIES)]
        share = [min(max((y - bottom) / max(top - bottom, 1e-9), 0), 1) for y in ys]
        pts = np.array([(px(x), int(y1 - (y1 - y0) * v)) for x, v in zip(sx, share)], np.int32).reshape(-1, 2)
        if len(pts) > 1:
            cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        elif len(pts) == 1:  # a line of one point would draw nothing
            cv2.circle(img, (int(pts[0, 0]), int(pts[0, 1])), 3, colour, -1, cv2.LINE_AA)
        cv2.putText(img, name, (x1 - 90, y0 + 12 + 11 * k), FONT, 0.32, colour, 1, cv2.LINE_AA)
    return img


def _finite(xs: list[float], ys: list[float]) -> tuple[list[float], list[float]]:
    kept = [(x, y) for x, y in zip(xs, ys) if np.isfinite(x) and np.isfinite(y)]
    return [x for x, _ in kept], [y for _, y in kept]
