"""The dense baseline FipTR replaces (FIERY / PowerBEV style): per-cell segmentation, instance centerness,
offset and backward flow heads on the predicted future BEV maps, and the post-processing that turns them into
instance ids (centre NMS, offset grouping, flow-based id association across frames)."""

from fiptr.baselines.dense.losses import DenseCriterion, DenseTerms, dense_targets, uncertainty_weighted
from fiptr.baselines.dense.model import DenseBaseline, DenseHeads, build_dense_model
from fiptr.baselines.dense.postprocess import associate_ids, find_centres, group_cells, predict_dense_instances
from fiptr.model.family import ModelFamily

DENSE = ModelFamily("dense", build_model=build_dense_model, build_criterion=DenseCriterion)

__all__ = [
    "DENSE",
    "DenseBaseline",
    "DenseCriterion",
    "DenseHeads",
    "DenseTerms",
    "build_dense_model",
    "uncertainty_weighted",
    "associate_ids",
    "dense_targets",
    "find_centres",
    "group_cells",
    "predict_dense_instances",
]
