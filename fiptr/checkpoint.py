"""A checkpoint of `fiptr train` as a typed object: saved atomically, loaded with weights_only=True, validated
once (entries, configs that parse whole, tensors, model revision), its configs parsed once.

On disk it stays a plain dict (`Checkpoint.state`), so checkpoints of every committed result still load:
model, optimizer, scheduler, step, config, data_config, world_size, rng, best, model_revision, bf16.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from fiptr.config import RunConfig
from fiptr.model import MODEL_REVISION
from fiptr.model.family import InstancePredictionModel, ModelFamily
from fiptr.models import family_of
from simdata.config import DatasetConfig, differing_fields, from_dict, to_dict
from simdata.storage import atomic_file

CHECKPOINT = "checkpoint.pt"
REQUIRED = ("model", "config", "data_config", "step")
FOR_RESUMING = ("optimizer", "scheduler", "rng")


@dataclass(frozen=True)
class Checkpoint:
    """What load_checkpoint returns: the file's dict and what it means."""

    path: Path
    state: dict[str, Any]
    run: RunConfig
    data: DatasetConfig

    @property
    def step(self) -> int:
        return int(self.state["step"])

    @property
    def weights(self) -> dict[str, torch.Tensor]:
        return self.state["model"]

    @property
    def bf16(self) -> bool | None:
        """The precision the run trained in; None before train.amp "auto" (then its config's amp decides)."""
        value = self.state.get("bf16")
        return None if value is None else bool(value)

    @property
    def best(self) -> dict[str, Any] | None:
        return self.state.get("best")

    @property
    def cameras(self) -> bool:
        return self.run.model.encoder.input == "cameras"

    def require_training_state(self) -> None:
        missing = [k for k in FOR_RESUMING if k not in self.state]
        if missing:
            raise ValueError(f"{self.path}: cannot resume (no {missing[0]!r} entry)")

    def check_data(self, data_config: dict[str, Any], data_dir: Path) -> None:
        """It runs only on data of its grid, window and (camera track) cameras; name what differs."""
        fields = [("grid",), ("labels", "past_frames"), ("labels", "future_frames")]
        fields += [("camera",)] if self.cameras else []
        for keys in fields:
            theirs: Any = self.state["data_config"]
            ours: Any = data_config
            for k in keys:
                theirs, ours = theirs.get(k), ours.get(k)
            if theirs != ours:
                raise ValueError(f"{self.path} was trained on data with another {'.'.join(keys)} than {data_dir} "
                                 f"({theirs!r} there, {ours!r} here)")  # fmt: skip

    def load_into(self, model: nn.Module) -> None:
        """Its weights into `model`; ValueError naming the file (not load_state_dict's RuntimeError) on a misfit."""
        try:
            model.load_state_dict(self.weights)
        except RuntimeError as e:
            lines = [line.strip() for line in str(e).splitlines() if line.strip()]
            detail = lines[1] if len(lines) > 1 else lines[0]  # the first line only says "Error(s) in loading ..."
            raise ValueError(f"{self.path}: the checkpoint's weights do not fit its config ({detail})") from e

    def model(self, device: torch.device | str = "cpu",
              family: ModelFamily | None = None) -> InstancePredictionModel:  # fmt: skip
        """Its model (of `family`, default the one its config's model.kind names) in eval mode on `device`."""
        family = family or family_of(self.run.model.kind)
        model = family.build_model(self.run.model, self.data)
        self.load_into(model)
        return model.to(device).eval()


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """torch.save under a temporary name, then rename: a kill or full disk never leaves half a checkpoint
    under the real name, and the previous checkpoint stays until the new one is whole."""
    with atomic_file(path) as tmp, open(tmp, "wb") as f:
        torch.save(state, f)  # into a file object: a failed write is an OSError with its errno, not torch's own


def load_checkpoint(path: Path, device: torch.device | str = "cpu") -> Checkpoint:
    """A checkpoint written by `fiptr train`; ValueError naming the file if it is not one or is damaged."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint")
    try:
        state = torch.load(path, map_location=device, weights_only=True)
    except Exception as e:  # torch raises RuntimeError, UnpicklingError, EOFError, ... for a damaged file
        raise ValueError(f"{path}: not a readable fiptr checkpoint ({type(e).__name__}: {e})") from e
    missing = [k for k in REQUIRED if not isinstance(state, dict) or k not in state]
    if missing:
        raise ValueError(f"{path}: not a fiptr checkpoint (no {missing[0]!r} entry)")
    try:  # the configs parse whole (types, ranges, no unknown keys), so no later lookup meets a hole
        run, data = from_dict(RunConfig, state["config"]), from_dict(DatasetConfig, state["data_config"])
    except ValueError as e:
        raise ValueError(f"{path}: a damaged checkpoint ({e})") from e
    weights = state["model"]
    if not isinstance(weights, dict) or not all(isinstance(v, torch.Tensor) for v in weights.values()):
        raise ValueError(f"{path}: a damaged checkpoint (entry 'model' is not a mapping of tensors)")
    if not isinstance(state["step"], int) or state["step"] < 0:
        raise ValueError(f"{path}: a damaged checkpoint (entry 'step' is {state['step']!r})")
    revision = state.get("model_revision", 1)
    if revision != MODEL_REVISION:
        raise ValueError(f"{path}: written by fiptr's model revision {revision}, whose weights mean something "
                         f"else than revision {MODEL_REVISION}'s (fiptr.model.MODEL_REVISION); retrain it")  # fmt: skip
    return Checkpoint(path=path, state=state, run=run, data=data)


def same_config(stored: Any, run: RunConfig) -> bool:
    """A checkpoint's config is the run's if it reads back as it, fields added since with their defaults (so a
    run written before a new config field resumes under the newer code)."""
    try:
        return from_dict(RunConfig, stored) == run
    except (ValueError, TypeError):
        return False


def config_difference(stored: Any, run: RunConfig) -> str:
    """'' where `same_config(stored, run)`; else up to three of the fields that differ, as 'FIELD: X there, Y
    here'."""
    if same_config(stored, run):
        return ""
    theirs, ours = stored if isinstance(stored, dict) else {}, to_dict(run)
    try:  # name the field that differs, not one added since (absent there)
        theirs = to_dict(from_dict(RunConfig, theirs))
    except (ValueError, TypeError):
        pass
    return ", ".join(f"{k}: {_leaf(theirs, k)!r} there, {_leaf(ours, k)!r} here"
                     for k in differing_fields(theirs, ours)[:3]) or "no config kept"  # fmt: skip


def check_resumable(state: dict[str, Any], run: RunConfig, world_size: int, path: Path) -> None:
    """--resume continues only the run that wrote the checkpoint: same config, same number of ranks."""
    shown = config_difference(state.get("config"), run)
    if shown:
        raise ValueError(f"--resume: {path} was trained with another config ({shown}); use a new --out")
    if int(state.get("world_size", 1)) != world_size:
        raise ValueError(
            f"--resume: {path} was written by a run on {state.get('world_size', 1)} ranks, this one has "
            f"{world_size}; the global batch would change (resume with the same --nproc_per_node)"
        )


def _leaf(d: dict[str, Any], dotted: str) -> Any:
    for key in dotted.split("."):
        d = d.get(key) if isinstance(d, dict) else None  # type: ignore[assignment]
    return d
