"""FipTR in plain PyTorch, one file per part of the paper.

Shape glossary used in every docstring: B batch, T_in input frames (t = -2..0), T_out future frames (t = 1..4),
T = T_out + 1 predicted frames (t = 0..4), N cameras, Q instance queries, C channels, H, W BEV cells
(rows along ego y, columns along ego x), h, w image pixels, G ground-truth instances of one sample.
Flow is in BEV cells, channels (dx, dy) = (columns, rows), as the labels.
"""
