"""The OpenCV line charts (fiptr.charts.lines, the pictures' fallback without matplotlib): the x axis spans the
lines, ticks and marks, and a chart of one point still draws."""

import numpy as np

from fiptr.charts import BOX, SERIES, SIZE, lines


def columns_of(img: np.ndarray, colour: tuple[int, ...]) -> np.ndarray:
    x0, y0, x1, y1 = BOX
    inside = img[y0 : y1 + 1, x0 : x1 + 1]  # the plot area: the legend's text is drawn in the colour too
    hit = np.all(inside == np.array(colour, np.uint8), axis=-1)
    hit[:40, -95:] = False  # the legend's corner
    return np.nonzero(hit.any(axis=0))[0] + x0


def test_a_line_from_the_first_to_the_last_x_spans_the_plot_area():
    img = lines("t", {"a": ([0.0, 10.0], [50.0, 50.0])}, top=100.0, ticks=[0.0, 5.0, 10.0])
    assert img.shape == (SIZE[1], SIZE[0], 3)
    cols = columns_of(img, SERIES[0])
    assert abs(cols.min() - BOX[0]) <= 1 and abs(cols.max() - BOX[2]) <= 1


def test_ticks_beyond_the_lines_widen_the_axis_instead_of_leaving_the_picture():
    # a line over the first half of the axis when the ticks go on to twice its last x
    img = lines("t", {"a": ([0.0, 10.0], [50.0, 50.0])}, top=100.0, ticks=[0.0, 10.0, 20.0])
    cols = columns_of(img, SERIES[0])
    middle = (BOX[0] + BOX[2]) / 2
    assert abs(cols.min() - BOX[0]) <= 1 and abs(cols.max() - middle) <= 2


def test_one_validation_at_a_tick_of_zero_draws():
    # a suite's first record: one validation at 0.03 training minutes, the minute ticks [0]
    img = lines("t", {"a": ([0.034], [3.3])}, top=100.0, ticks=[0.0])
    assert abs(columns_of(img, SERIES[0]).mean() - BOX[2]) <= 3  # its dot at the right end of 0..0.034
    img = lines("t", {"a": ([2.0], [40.0])}, top=100.0)  # one x, no other: a unit-wide axis around it
    cols = columns_of(img, SERIES[0])
    assert cols.size and abs(cols.mean() - (BOX[0] + BOX[2]) / 2) <= 3


def test_marks_widen_the_axis_and_points_without_a_finite_value_are_left_out():
    nan = float("nan")
    img = lines("t", {"a": ([0.0, 5.0, 10.0], [50.0, nan, 50.0])}, top=100.0, marks={"end": 20.0})
    cols = columns_of(img, SERIES[0])
    assert abs(cols.min() - BOX[0]) <= 1 and abs(cols.max() - (BOX[0] + BOX[2]) / 2) <= 2
    assert lines("t", {"a": ([1.0], [nan])}, top=100.0).shape == (SIZE[1], SIZE[0], 3)  # nothing left to draw
    assert lines("t", {}, top=100.0).shape == (SIZE[1], SIZE[0], 3)
