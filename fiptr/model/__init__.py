"""FipTR in plain PyTorch, one file per part of the paper.

Shape glossary used in every docstring: B batch, T_in input frames (t = -2..0), T_out future frames (t = 1..4),
T = T_out + 1 predicted frames (t = 0..4), N cameras, Q instance queries, C channels, H, W BEV cells
(rows along ego y, columns along ego x), h, w image pixels, G ground-truth instances of one sample.
Flow is in BEV cells, channels (dx, dy) = (columns, rows), as the labels.
"""

# What a checkpoint's weights mean, beyond its config. Bumped when the same config builds a model whose weights
# mean something else, so that such checkpoints are refused and benchmark records are not reused across the change.
# 1: until 2026-12-16. 2: box centres coded in metres (were normalised to [0, 1]), F0's sine positional encoding,
# xavier init of the reference layer, fp32 box and mask heads under autocast.
MODEL_REVISION = 2
