"""The suites' charts for a paper, drawn with matplotlib and saved as PNG and SVG: the `plots` extra
(`pip install -e ".[plots]"`). Where matplotlib is absent, benchmarks.plots and benchmarks.curves keep their
OpenCV drawings (PNG only), so nothing else needs it.

The SVGs are byte-for-byte reproducible (no date, fixed element ids) and keep their text as text.
"""

from __future__ import annotations

import importlib.util
import io
import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from simdata.storage import write_bytes_atomic

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from benchmarks.verdicts import Difference

STYLE: dict[str, Any] = {"svg.fonttype": "none", "svg.hashsalt": "fiptr", "font.size": 9, "axes.spines.top": False,
         "axes.spines.right": False, "axes.grid": True, "grid.alpha": 0.3}  # fmt: skip


def have_matplotlib() -> bool:
    return importlib.util.find_spec("matplotlib") is not None


@contextmanager
def style() -> Iterator[None]:
    import matplotlib

    with matplotlib.rc_context():
        for key, value in STYLE.items():  # one by one: matplotlib's stubs type the keys as a Literal
            matplotlib.rcParams[key] = value  # type: ignore[index]
        yield


def save(fig: Figure, stem: Path) -> list[Path]:
    """stem.png (150 dpi) and stem.svg, each written whole or not at all."""
    written = []
    for suffix, extra in (
        (".png", {"dpi": 150, "metadata": {"Software": None}}),
        (".svg", {"metadata": {"Date": None}}),
    ):
        buf = io.BytesIO()
        with style():
            fig.savefig(buf, format=suffix[1:], bbox_inches="tight", **extra)
        path = stem.with_suffix(suffix)
        write_bytes_atomic(path, buf.getvalue())
        written.append(path)
    return written


def legend_below(fig: Figure, ax: Any, *, columns: int, row: float) -> None:
    """The figure's legend (the lines of `ax`) centred below the panels, `row` of the figure's height a row."""
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), columns), frameon=False,
               bbox_to_anchor=(0.5, -0.02 - row * math.ceil(len(labels) / columns)))  # fmt: skip


def horizon_figure(curves: dict[str, dict[str, list[float]]], panels: tuple[tuple[str, str], ...],
                   dt_s: float = 0.5) -> Figure:  # fmt: skip
    """One panel per metric (value in percent against seconds ahead), one line per entry, the legend below."""
    from matplotlib.figure import Figure

    with style():
        fig = Figure(figsize=(2.6 * len(panels), 2.9))
        axes = fig.subplots(1, len(panels), sharey=True)
        for ax, (key, title) in zip(axes, panels):
            for name, c in curves.items():
                ax.plot([t * dt_s for t in range(len(c[key]))], c[key], marker="o", markersize=3, label=name)
            ax.set(title=f"{title} (%)", xlabel="seconds ahead", ylim=(0, 100))
        legend_below(fig, axes[0], columns=4, row=0.06)
        fig.tight_layout()
    return fig


def learning_figure(curves: dict[str, dict[str, Any]], smoothed: dict[str, tuple[list[int], list[float]]],
                    smooth_steps: int) -> Figure:  # fmt: skip
    """A row per run (benchmarks.curves.read_curve): the training loss (a running mean, `smoothed`) beside the
    validation loss, then validation VPQ and IoU near and far against the step; the best step marked."""
    from matplotlib.figure import Figure

    with style():
        fig = Figure(figsize=(10.5, 2.8 * len(curves)))
        axes = fig.subplots(len(curves), 3, squeeze=False)
        for row, (name, c) in zip(axes, curves.items()):
            val_steps = [r["step"] for r in c["val"]]
            row[0].plot(*smoothed[name], label=f"train (mean of {smooth_steps} steps)")
            row[0].plot(val_steps, [r.get("loss", math.nan) for r in c["val"]], marker="o", markersize=3, label="val")
            row[0].set(title=f"{name}: loss", xlabel="step")
            row[0].legend(frameon=False)
            for ax, (metric, label) in zip(row[1:], (("vpq", "VPQ"), ("iou", "IoU"))):
                for r in ("near", "far"):
                    ax.plot(val_steps, [100 * v[f"{metric}_{r}"] for v in c["val"]], marker="o", markersize=3,
                            label=f"{label} {r}")  # fmt: skip
                if c["stopped"]:
                    ax.axvline(c["stopped"]["best"]["step"], color="grey", linestyle=":", label="best")
                ax.set(title=f"validation {label} (%)", xlabel="step", ylim=(0, 100))  # the row's name: its loss panel
                ax.legend(frameon=False)
        fig.tight_layout()
    return fig


def scenario_figure(means: dict[str, dict[str, dict[str, float]]], scenarios: list[str], titles: dict[str, str],
                    labels: list[str]) -> Figure:  # fmt: skip
    """A panel per metric (2 x 2): a group of bars per scenario (named by `labels`), a bar per entry
    (means[entry][scenario][key], in percent), the legend below."""
    from matplotlib.figure import Figure

    with style():
        fig = Figure(figsize=(10.5, 5.6))
        axes = fig.subplots(2, 2, sharey=True).ravel()
        width = 0.8 / max(len(means), 1)
        for ax, (key, title) in zip(axes, titles.items()):
            for k, (name, by_scenario) in enumerate(means.items()):
                xs = [g + (k - (len(means) - 1) / 2) * width for g in range(len(scenarios))]
                ax.bar(xs, [by_scenario.get(s, {}).get(key, math.nan) for s in scenarios], width, label=name)
            ax.set_xticks(range(len(scenarios)), labels)
            ax.set(title=f"{title} (%) by scenario", ylim=(0, 100))
        legend_below(fig, axes[0], columns=4, row=0.04)
        fig.tight_layout()
    return fig


def minutes_figure(series: dict[str, dict[str, tuple[list[float], list[float]]]], titles: dict[str, str]) -> Figure:
    """A panel per metric key of `series` (key -> entry -> (training minutes, value in percent)), titled by
    `titles`: a line per entry, the legend below."""
    from matplotlib.figure import Figure

    with style():
        fig = Figure(figsize=(4.2 * len(series), 3.3))
        axes = fig.subplots(1, len(series), sharey=True, squeeze=False)[0]
        for ax, (key, by_entry) in zip(axes, series.items()):
            for name, (minutes, values) in by_entry.items():
                ax.plot(minutes, values, marker="o", markersize=3, label=name)
            ax.set(title=f"validation {titles[key]} (%)", xlabel="training minutes", ylim=(0, 100))
        legend_below(fig, axes[0], columns=3, row=0.07)
        fig.tight_layout()
    return fig


VERDICT_COLOURS = {"held": "tab:green", "did not hold": "tab:red", "not separable from noise": "tab:grey",
                   "one seed": "tab:grey"}  # fmt: skip


def claims_figure(rows: list[tuple[str, list[Difference]]], titles: tuple[str, str], beyond: int) -> Figure:
    """A panel per metric position (titles: the first and second metric of most claims): a row per claim (its
    label, top to bottom; from row `beyond` on, the questions beyond the paper, under a dashed line), its
    difference of the means in points with the interval its verdict tests, coloured by the verdict (a hollow dot
    with one seed), and the paper's difference on nuScenes as a cross; a paper's difference beyond the panel's
    range (which this benchmark's differences set) is an arrow at its edge, with its value."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    with style():
        fig = Figure(figsize=(10.5, 1.5 + 0.27 * len(rows)), layout="constrained")
        axes = fig.subplots(1, 2, sharey=True)
        for k, (ax, title) in enumerate(zip(axes, titles)):
            ours = [x for _, ds in rows for x in (ds[k].value, *(ds[k].interval or ())) if math.isfinite(x)]
            low, high = min([0.0, *ours]), max([0.0, *ours])
            pad = 0.08 * (high - low or 1.0)
            low, high = low - pad, high + pad
            for y, (_, differences) in enumerate(rows):
                d = differences[k]
                colour = VERDICT_COLOURS[d.verdict]
                if d.interval is not None:
                    ax.plot(d.interval, (y, y), color=colour, linewidth=2, solid_capstyle="butt")
                hollow = d.verdict == "one seed"
                ax.plot(d.value, y, "o", markersize=5, color=colour, markerfacecolor="white" if hollow else colour)
                if d.paper is not None and low <= d.paper <= high:
                    ax.plot(d.paper, y, "x", markersize=5, color="black")
                elif d.paper is not None:
                    edge, marker, align = (high, ">", "right") if d.paper > high else (low, "<", "left")
                    ax.plot(edge, y, marker, markersize=5, color="black", clip_on=False)
                    ax.annotate(f"{d.paper:+.1f}", (edge, y), xytext=(-7 if align == "right" else 7, 0),
                                textcoords="offset points", ha=align, va="center", fontsize=7)  # fmt: skip
            ax.axvline(0, color="black", linewidth=0.8)
            if 0 < beyond < len(rows):
                ax.axhline(beyond - 0.5, color="grey", linestyle="--", linewidth=0.8)
            ax.set(title=title, xlabel="the first entry minus the second (points)", xlim=(low, high),
                   ylim=(len(rows) - 0.5, -0.5))  # fmt: skip
        axes[0].set_yticks(range(len(rows)), [label for label, _ in rows])
        legend = [Line2D([], [], color=VERDICT_COLOURS[v], marker="o", linewidth=2, label=v)
                  for v in ("held", "did not hold", "not separable from noise")]  # fmt: skip
        legend += [Line2D([], [], linestyle="", marker="o", color="tab:grey", markerfacecolor="white",
                          label="one seed"),
                   Line2D([], [], color="black", marker="x", linestyle="", label="the paper (nuScenes)"),
                   Line2D([], [], color="black", marker=">", linestyle="", label="the paper, off the axis"),
                   Line2D([], [], color="grey", linestyle="--", linewidth=0.8,
                          label="below: beyond the paper")]  # fmt: skip
        fig.legend(handles=legend, loc="outside lower center", ncol=4, frameon=False)
    return fig
