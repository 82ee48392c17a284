"""The dense baseline FipTR replaces (FIERY / PowerBEV style): per-cell segmentation, instance centerness,
offset and backward flow heads on the predicted future BEV maps, and the post-processing that turns them into
instance ids (centre NMS, offset grouping, flow-based id association across frames)."""

from fiptr.baselines.dense.losses import DenseCriterion, dense_targets
from fiptr.baselines.dense.model import DenseBaseline, DenseHeads
from fiptr.baselines.dense.postprocess import associate_ids, find_centres, group_cells, predict_dense_instances

__all__ = [
    "DenseBaseline",
    "DenseCriterion",
    "DenseHeads",
    "associate_ids",
    "dense_targets",
    "find_centres",
    "group_cells",
    "predict_dense_instances",
]
