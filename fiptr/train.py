"""`fiptr train`: AdamW with warm-up + cosine, gradient clipping, optional bf16 autocast, metrics.jsonl,
periodic validation IoU/VPQ, atomic checkpoints (plain dicts, loadable with weights_only=True), --resume.

A run is a pure function of (config, data, seed): the sample order is a seeded permutation per epoch indexed
by the global step, so a resumed run continues the same sequence.

Under `torchrun` (fiptr.distributed) each of the N ranks trains on its slice of every global batch of
N x batch_size samples with DistributedDataParallel; batch norm and the loss normalisers are synchronised, so
the run matches one process with batch N x batch_size. Rank 0 alone validates, logs and writes checkpoints.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Sampler
from tqdm import tqdm

from fiptr import distributed
from fiptr.checkpoint import CHECKPOINT, check_resumable, load_checkpoint, save_checkpoint
from fiptr.config import RunConfig
from fiptr.evaluate import evaluate_model, model_predictor
from fiptr.metrics_log import METRICS, MetricsLog, tensorboard_writer, truncate_metrics
from fiptr.model import MODEL_REVISION
from fiptr.model.family import Criterion, InstancePredictionModel, ModelFamily
from fiptr.models import family_of
from fiptr.pictures import prediction_strip
from fiptr.precision import uses_bf16
from simdata.config import DatasetConfig, to_dict
from simdata.dataset import SimBEVDataset, collate, to_device
from simdata.datasets import open_dataset
from simdata.lock import folder_lock
from simdata.storage import DatasetError

ModuleT = TypeVar("ModuleT", bound=nn.Module)


class StepSampler(Sampler[int]):
    """Virtual indices epoch * n + i for steps start_step, start_step + 1, ...; epoch e's order is randperm(n)
    seeded by (seed, e). EpochIndexed turns them back into (sample, epoch) for the augmentation draws.

    With world_size ranks, step s's global batch is positions [s G, (s + 1) G) of that sequence (G = world_size
    batch_size) and rank r takes the r-th run of batch_size of them: DistributedSampler's job, but resumable
    at any step and independent of the number of ranks.
    """

    def __init__(
        self, n: int, *, batch_size: int, seed: int, start_step: int = 0, rank: int = 0, world_size: int = 1
    ) -> None:
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} out of range for world size {world_size}")
        self.n, self.batch_size, self.seed = n, batch_size, seed
        self.rank, self.world_size = rank, world_size
        self.start = start_step * batch_size * world_size

    def __iter__(self) -> Iterator[int]:
        position = self.start
        while True:
            epoch, offset = divmod(position, self.n)
            order = torch.randperm(self.n, generator=torch.Generator().manual_seed(self.seed * 100003 + epoch))
            for k, i in enumerate(order[offset:].tolist(), start=position):
                if (k // self.batch_size) % self.world_size == self.rank:
                    yield epoch * self.n + i
            position = (epoch + 1) * self.n


class EpochIndexed(torch.utils.data.Dataset):
    """SimBEVDataset addressed by StepSampler's virtual indices, so augmentation differs per epoch."""

    def __init__(self, ds: SimBEVDataset) -> None:
        self.ds = ds

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, virtual: int) -> dict[str, torch.Tensor]:
        epoch, i = divmod(virtual, len(self.ds))
        return self.ds.get(i, epoch)


def lr_factor(step: int, run: RunConfig) -> float:
    """Linear warm-up from 1/3 (as the released schedule), then cosine down to min_lr_ratio."""
    t = run.train
    if step < t.warmup_steps:
        return 1 / 3 + (2 / 3) * step / max(t.warmup_steps, 1)
    progress = (step - t.warmup_steps) / max(t.steps - t.warmup_steps, 1)
    return t.min_lr_ratio + (1 - t.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


def to_training_layout(model: ModuleT, run: RunConfig) -> ModuleT:
    """The model in the memory format its step runs fastest in (TrainConfig.channels_last); the same weights."""
    if run.train.channels_last:
        model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # torch's stubs lack the keyword
    return model


def build_optimizer(model: InstancePredictionModel, run: RunConfig) -> torch.optim.Optimizer:
    """AdamW as the released config, fused into one kernel call per step unless train.fused_adamw is False; the
    pretrained parameters (if any) in a second group at train.backbone_lr_mult times the learning rate."""
    t = run.train
    pretrained = {id(p) for p in model.pretrained_parameters()}
    groups: list[dict[str, Any]] = [{"params": [p for p in model.parameters() if id(p) not in pretrained]}]
    if pretrained:
        groups.append({"params": [p for p in model.parameters() if id(p) in pretrained],
                       "lr": t.lr * t.backbone_lr_mult})  # fmt: skip
    return torch.optim.AdamW(groups, lr=t.lr, weight_decay=t.weight_decay, fused=t.fused_adamw or None)


def compute_losses(
    model: nn.Module,
    criterion: Criterion,
    batch: dict[str, Any],
    amp: bool,
    ctx: distributed.Context | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The total and the unweighted terms of one batch; `model` may be wrapped in DDP."""
    device = next(model.parameters()).device
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
        outputs = model(batch)
    return losses_of_outputs(outputs, criterion, batch, ctx)


def losses_of_outputs(
    outputs: dict[str, Any], criterion: Criterion, batch: dict[str, Any], ctx: distributed.Context | None = None
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The total and the unweighted terms of a forward's outputs (training, and validation loss)."""
    count_mean = ctx.count_mean if ctx is not None and ctx.distributed else None
    outputs = {k: _to_float(v) for k, v in outputs.items()}  # losses in fp32 whatever the autocast did
    return criterion(outputs, batch, count_mean)


def _to_float(v: Any) -> Any:
    if isinstance(v, torch.Tensor):
        return v.float()
    if isinstance(v, list):
        return [{k: x.float() for k, x in d.items()} for d in v]
    return v


def train(run: RunConfig, data_dir: Path, out_dir: Path, *, device: str = "cpu", resume: bool = False,
          progress: bool = True, family: ModelFamily | None = None, tensorboard: bool = False,
          data_config: DatasetConfig | None = None) -> dict[str, Any]:  # fmt: skip
    """Train the model of `family` (default: the one run.model.kind names) on `data_dir`'s train split into
    `out_dir`; return the last validation metrics. `tensorboard` mirrors metrics.jsonl into out_dir/tensorboard
    (fiptr.metrics_log). `data_dir` is a generated dataset or a nuScenes-format folder (simdata.open_dataset);
    `data_config` gives the grid, window and image size of a nuScenes folder that is not an export.

    Launched by torchrun, every rank calls this; see the module docstring.
    """
    family = family or family_of(run.model.kind)
    ctx = distributed.init(device)
    finished = False
    try:
        with folder_lock(out_dir) if ctx.is_main else contextlib.nullcontext():  # one job per run folder
            result = _train(run, Path(data_dir), Path(out_dir), ctx, family, resume=resume, data_config=data_config,
                            progress=progress and ctx.is_main, tensorboard=tensorboard)  # fmt: skip
        finished = True
        return result
    except OSError as e:  # a write cut short (a full disk) often names no file: name the run's folder
        if e.filename is None:
            raise OSError(e.errno, e.strerror or str(e), str(out_dir)) from e
        raise
    finally:
        distributed.shutdown(ctx, finished=finished)


def _train(run: RunConfig, data_dir: Path, out_dir: Path, ctx: distributed.Context, family: ModelFamily, *,
           resume: bool, progress: bool, tensorboard: bool,
           data_config: DatasetConfig | None) -> dict[str, Any]:  # fmt: skip
    if ctx.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(run.train.seed)  # the only global generator in use: data draws have their own seeds
    cameras = run.model.encoder.input == "cameras"
    ds = open_dataset(data_dir, "train", config=data_config, cameras=cameras, augment=cameras, seed=run.train.seed)
    val = open_dataset(data_dir, "val", config=data_config, cameras=cameras, verify=ctx.is_main)
    for split in (ds, val):
        if len(split) == 0:
            raise DatasetError(f"{data_dir}: its {split.split} split has no samples; training needs train and val")
    data_cfg: DatasetConfig = ds.config
    dev = ctx.device
    model = to_training_layout(family.build_model(run.model, data_cfg).to(dev), run)
    criterion = family.build_criterion(run.model, ds.grid).to(dev)
    optimizer = build_optimizer(model, run)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, run))
    step = 0
    best = {"step": 0, "score": -math.inf}  # the best validation VPQ so far, for train.patience
    ckpt_path = out_dir / CHECKPOINT
    stored_bf16 = None
    if resume and ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path, dev)
        check_resumable(ckpt.state, run, ctx.world_size, ckpt_path)
        ckpt.check_data(to_dict(data_cfg), data_dir)
        ckpt.require_training_state()
        ckpt.load_into(model)
        optimizer.load_state_dict(ckpt.state["optimizer"])
        scheduler.load_state_dict(ckpt.state["scheduler"])
        step, best = ckpt.step, ckpt.best or best
        stored_bf16 = ckpt.bf16  # None before train.amp "auto": then the config's amp decides
        torch.set_rng_state(ckpt.state["rng"]["torch"])
    if ctx.is_main:  # records past the checkpoint, or of a run that failed before its first one, go
        truncate_metrics(out_dir / METRICS, step)
    trained: nn.Module = model
    if ctx.distributed:
        trained = DistributedDataParallel(distributed.sync_batchnorm(model, dev))
    # "auto" is resolved once per run and kept in its checkpoint: a run resumed on other hardware keeps its precision
    amp = uses_bf16(run.train.amp, dev) if stored_bf16 is None else bool(stored_bf16)
    sampler = StepSampler(len(ds), batch_size=run.train.batch_size, seed=run.train.seed, start_step=step,
                          rank=ctx.rank, world_size=ctx.world_size)  # fmt: skip
    loader = DataLoader(
        EpochIndexed(ds), batch_size=run.train.batch_size, collate_fn=collate, num_workers=run.train.workers,
        sampler=sampler, persistent_workers=run.train.workers > 0,
        generator=torch.Generator().manual_seed(run.train.seed),  # its own: iter() would draw from the global RNG
    )  # fmt: skip
    writer = tensorboard_writer(out_dir, step) if tensorboard and ctx.is_main else None
    log = MetricsLog(out_dir / METRICS, writer) if ctx.is_main else None
    bar = tqdm(total=run.train.steps, initial=step, desc="train", unit="step", disable=not progress, dynamic_ncols=True)
    trained.train()
    start, seen = time.perf_counter(), 0
    last_val: dict[str, Any] = {}
    batches = iter(loader)
    while step < run.train.steps:
        batch = to_device(next(batches), dev)
        total, terms = compute_losses(trained, criterion, batch, amp, ctx)
        # every rank takes the same decision: a NaN on one rank would otherwise hang the others in all_reduce
        if not torch.isfinite(ctx.mean(total)):
            raise FloatingPointError(
                f"loss is {total.item()} at step {step}; the last good checkpoint is {ckpt_path}"
                + "".join(f"; {k}={v.item():.4g}" for k, v in terms.items())
            )
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), run.train.grad_clip)
        optimizer.step()
        scheduler.step()
        step += 1
        seen += len(batch["instance"]) * ctx.world_size
        log_now = step % run.train.log_every == 0 or step == run.train.steps
        if log_now:  # the global batch's loss: the mean of the ranks' (each normalised by the global counts)
            total = ctx.mean(total)
            terms = {k: ctx.mean(v) for k, v in terms.items()}
        bar.update()
        bar.set_postfix(loss=f"{total.item():.3f}")
        if log_now and log is not None:
            elapsed = time.perf_counter() - start
            record = {"step": step, "loss": total.item(), **{k: v.item() for k, v in terms.items()},
                      "grad_norm": float(grad_norm), "lr": scheduler.get_last_lr()[0],
                      "samples_per_s": seen / elapsed, "elapsed_s": elapsed}  # fmt: skip
            log.write(record)
        if step % run.train.val_every == 0 or step == run.train.steps:
            plateau = torch.zeros(())
            if ctx.is_main and log is not None:
                last_val = validate_and_save(model, val, run, step, optimizer, scheduler, data_cfg, ctx, ckpt_path,
                                             log, amp, criterion, best)  # fmt: skip
                trained.train()
                patience = run.train.patience
                plateau.fill_(float(patience > 0 and step - best["step"] >= patience * run.train.val_every))
            ctx.barrier()  # the other ranks wait for rank 0's validation and checkpoint
            if float(ctx.mean(plateau)) > 0:  # rank 0's decision, seen by every rank
                if log is not None:
                    log.write({"step": step, "stopped": "plateau", "best": best})
                break
    bar.close()
    if log is not None:
        log.close()
    return last_val


def validate_and_save(model: InstancePredictionModel, val: SimBEVDataset, run: RunConfig, step: int,
                      optimizer: torch.optim.Optimizer, scheduler: torch.optim.lr_scheduler.LRScheduler,
                      data_cfg: DatasetConfig, ctx: distributed.Context, ckpt_path: Path, log: MetricsLog,
                      amp: bool, criterion: Criterion, best: dict[str, Any]) -> dict[str, Any]:  # fmt: skip
    """Validation IoU/VPQ and losses (all of val at the last step) into metrics.jsonl, `best` updated, then the
    checkpoint (rank 0)."""
    limit = None if step == run.train.steps else run.train.val_samples

    def val_losses(outputs: dict[str, Any], batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        total, terms = losses_of_outputs(outputs, criterion, batch)
        return {"loss": total, **terms}

    result = evaluate_model(model, val, device=ctx.device, threshold=run.model.mask_threshold, limit=limit, amp=amp,
                            progress=False, loss_fn=val_losses)  # fmt: skip
    score = (result["vpq_near"] + result["vpq_far"]) / 2
    if score > best["score"]:
        best.update(step=step, score=score)
    log.write({"step": step, "split": "val", **_scores(result), **result["losses"]})
    if log.writer is not None:  # what the model predicts on the first validation sample, for TensorBoard
        sample = val[0]
        pred = model_predictor(model, str(ctx.device), run.model.mask_threshold, amp)(sample)
        log.picture("val/prediction", prediction_strip(sample["instance"].numpy(), pred, sample["drivable"].numpy()),
                    step)  # fmt: skip
    state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
             "step": step, "config": to_dict(run), "data_config": to_dict(data_cfg), "world_size": ctx.world_size,
             "rng": {"torch": torch.get_rng_state()}, "best": dict(best), "model_revision": MODEL_REVISION,
             "bf16": amp}  # fmt: skip
    save_checkpoint(ckpt_path, state)
    return result


def _scores(result: dict[str, Any]) -> dict[str, Any]:
    return {k: result[k] for k in ("iou_near", "iou_far", "vpq_near", "vpq_far", "samples")}
