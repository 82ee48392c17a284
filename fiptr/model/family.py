"""What the run layer (train, evaluate, the benchmark) knows of a model family, and all it knows: a model that
maps a batch to outputs and outputs to instance ids, and a criterion that maps outputs and the batch to losses.
FipTR (fiptr.model.fiptr.FIPTR) and the dense baseline (fiptr.baselines.dense.DENSE) are two; fiptr.models picks
one by ModelConfig.kind."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from fiptr.config import ModelConfig
from fiptr.model.losses import CountMean
from simdata.config import DatasetConfig
from simdata.geometry import BEVGrid


class InstancePredictionModel(nn.Module):
    """forward(batch) -> outputs (a dict of tensors, the family's own keys), and instances(outputs, threshold) ->
    instance ids [B, T, H, W] int64, consistent over time, for the metrics."""

    encoder: nn.Module
    predictor: nn.Module
    bev_stride: int
    thresholded = True  # whether `instances` reads its threshold (the dense post-processing has its own)

    @property
    def instance_head(self) -> nn.Module:
        """What maps the predicted future BEV features [B, T, C, H', W'] to the family's outputs (FipTR's instance
        masks decoder, the dense baseline's heads): the third stage for benchmarks.model_speed."""
        raise NotImplementedError

    def instances(self, out: dict[str, Any], threshold: float = 0.3) -> torch.Tensor:
        raise NotImplementedError

    def pretrained_parameters(self) -> list[nn.Parameter]:
        """The parameters that start from pretrained weights (those of every submodule whose class says
        `pretrained = True`, as the ImageNet camera backbone): the run layer trains them at a lower rate."""
        return [p for m in self.modules() if getattr(m, "pretrained", False) for p in m.parameters()]

    def foreground_probability(self, out: dict[str, Any]) -> torch.Tensor:
        """[B, T, H, W] the probability a cell holds a vehicle, before any threshold (for fiptr diagnose)."""
        raise NotImplementedError


class Criterion(nn.Module):
    """forward(outputs, batch, count_mean=None) -> (total, terms): the weighted total that training minimises and
    the unweighted terms (a scalar each) that metrics.jsonl logs. `outputs` are in fp32; `count_mean` maps a
    per-rank count to its mean over ranks (fiptr.distributed), None in one process."""

    def forward(self, outputs: dict[str, Any], batch: dict[str, Any],
                count_mean: CountMean | None = None) -> tuple[Tensor, dict[str, Tensor]]:  # fmt: skip
        raise NotImplementedError


@dataclass(frozen=True)
class ModelFamily:
    """A model family: how to build its model for a dataset, and its criterion for a grid, from a model config."""

    name: str
    build_model: Callable[[ModelConfig, DatasetConfig], InstancePredictionModel]
    build_criterion: Callable[[ModelConfig, BEVGrid], Criterion]
