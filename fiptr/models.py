"""The model families this project ships, picked by ModelConfig.kind: the one module that knows them all, above
both packages (fiptr.model, fiptr.baselines.dense), so neither imports the other's builder."""

from __future__ import annotations

from fiptr.config import ModelConfig
from fiptr.model.family import Criterion, InstancePredictionModel, ModelFamily
from simdata.config import DatasetConfig
from simdata.geometry import BEVGrid


def family_of(kind: str) -> ModelFamily:
    """The family of ModelConfig.kind ("fiptr" or "dense")."""
    if kind == "fiptr":
        from fiptr.model.fiptr import FIPTR

        return FIPTR
    if kind == "dense":
        from fiptr.baselines.dense import DENSE

        return DENSE
    raise ValueError(f"model.kind {kind!r} names no model family (fiptr, dense)")


def build_model(cfg: ModelConfig, data: DatasetConfig) -> InstancePredictionModel:
    """The model of cfg.kind for the data's grid, window and cameras."""
    return family_of(cfg.kind).build_model(cfg, data)


def build_criterion(cfg: ModelConfig, grid: BEVGrid) -> Criterion:
    """The training criterion of cfg.kind."""
    return family_of(cfg.kind).build_criterion(cfg, grid)
