"""`fiptr train`: AdamW with warm-up + cosine, gradient clipping, optional bf16 autocast, metrics.jsonl,
periodic validation IoU/VPQ, atomic checkpoints (plain dicts, loadable with weights_only=True), --resume.

A run is a pure function of (config, data, seed): the sample order is a seeded permutation per epoch indexed
by the global step, so a resumed run continues the same sequence.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader, Sampler
from tqdm import tqdm

from fiptr.config import RunConfig
from fiptr.evaluate import evaluate_model
from fiptr.model.fiptr import FipTR, build_model, build_targets
from fiptr.model.losses import SetCriterion, build_criterion, weighted_sum
from simdata.config import CLASSES, DatasetConfig, from_dict, to_dict
from simdata.dataset import SimBEVDataset, collate

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"


class StepSampler(Sampler[int]):
    """Virtual indices epoch * n + i for steps start_step, start_step + 1, ...; epoch e's order is randperm(n)
    seeded by (seed, e). EpochIndexed turns them back into (sample, epoch) for the augmentation draws."""

    def __init__(self, n: int, *, batch_size: int, seed: int, start_step: int = 0) -> None:
        self.n, self.batch_size, self.seed, self.start = n, batch_size, seed, start_step * batch_size

    def __iter__(self) -> Iterator[int]:
        position = self.start
        while True:
            epoch, offset = divmod(position, self.n)
            order = torch.randperm(self.n, generator=torch.Generator().manual_seed(self.seed * 100003 + epoch))
            for i in order[offset:].tolist():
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


def to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    return {k: [x.to(device) for x in v] if isinstance(v, list) else v.to(device) for k, v in batch.items()}


def compute_losses(
    model: FipTR, criterion: SetCriterion, batch: dict[str, Any], ds: SimBEVDataset, run: RunConfig, amp: bool
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    device = next(model.parameters()).device
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
        outputs = model(batch)
    outputs = {k: _to_float(v) for k, v in outputs.items()}  # losses in fp32 whatever the autocast did
    targets = build_targets(batch, ds.grid)
    losses = criterion(outputs, targets, flow=batch["flow"][:, 1:], flow_mask=batch["flow_mask"][:, 1:])
    if run.model.encoder.depth_supervision and "depth_logits" in outputs:
        from fiptr.model.encoder import depth_loss

        enc = run.model.encoder
        losses["loss_depth"] = depth_loss(
            outputs["depth_logits"], batch["depth"], depth_min_m=enc.depth_min_m, depth_max_m=enc.depth_max_m
        )
    return weighted_sum(losses, run.model.loss), losses


def _to_float(v: Any) -> Any:
    if isinstance(v, torch.Tensor):
        return v.float()
    if isinstance(v, list):
        return [{k: x.float() for k, x in d.items()} for d in v]
    return v


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path, device: torch.device | str = "cpu") -> dict[str, Any]:
    """A checkpoint written by `fiptr train` (plain dict; weights_only=True)."""
    if not Path(path).is_file():
        raise FileNotFoundError(f"{path}: no checkpoint")
    return torch.load(path, map_location=device, weights_only=True)


def train(run: RunConfig, data_dir: Path, out_dir: Path, *, device: str = "cpu", resume: bool = False,
          progress: bool = True) -> dict[str, Any]:  # fmt: skip
    """Train FipTR on `data_dir`'s train split into `out_dir`; return the last validation metrics."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(run.train.seed)  # the only global generator in use: data draws have their own seeds
    cameras = run.model.encoder.input == "cameras"
    ds = SimBEVDataset(data_dir, "train", cameras=cameras, augment=cameras, seed=run.train.seed)
    val = SimBEVDataset(data_dir, "val", cameras=cameras, verify=True)
    data_cfg: DatasetConfig = ds.config
    dev = torch.device(device)
    model = build_model(run.model, data_cfg).to(dev)
    criterion = build_criterion(run.model.matcher, run.model.loss, num_classes=len(CLASSES)).to(dev)
    optimizer = torch.optim.AdamW(model.parameters(), lr=run.train.lr, weight_decay=run.train.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, run))
    step = 0
    ckpt_path = out_dir / CHECKPOINT
    if resume and ckpt_path.exists():
        state = load_checkpoint(ckpt_path, dev)
        if state["config"] != to_dict(run):
            raise ValueError(f"--resume: {ckpt_path} was trained with another config; use a new --out")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        step = int(state["step"])
        torch.set_rng_state(state["rng"]["torch"])
    amp = run.train.amp == "bf16"
    loader = DataLoader(
        EpochIndexed(ds), batch_size=run.train.batch_size, collate_fn=collate, num_workers=run.train.workers,
        sampler=StepSampler(len(ds), batch_size=run.train.batch_size, seed=run.train.seed, start_step=step),
        persistent_workers=run.train.workers > 0,
        generator=torch.Generator().manual_seed(run.train.seed),  # its own: iter() would draw from the global RNG
    )  # fmt: skip
    log = open(out_dir / METRICS, "a")
    bar = tqdm(total=run.train.steps, initial=step, desc="train", unit="step", disable=not progress, dynamic_ncols=True)
    model.train()
    start, seen = time.perf_counter(), 0
    last_val: dict[str, Any] = {}
    batches = iter(loader)
    while step < run.train.steps:
        batch = to_device(next(batches), dev)
        total, terms = compute_losses(model, criterion, batch, ds, run, amp)
        if not torch.isfinite(total):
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
        seen += len(batch["instance"])
        bar.update()
        bar.set_postfix(loss=f"{total.item():.3f}")
        if step % run.train.log_every == 0 or step == run.train.steps:
            elapsed = time.perf_counter() - start
            record = {"step": step, "loss": total.item(), **{k: v.item() for k, v in terms.items()},
                      "grad_norm": float(grad_norm), "lr": scheduler.get_last_lr()[0],
                      "samples_per_s": seen / elapsed, "elapsed_s": elapsed}  # fmt: skip
            log.write(json.dumps(record) + "\n")
            log.flush()
        if step % run.train.val_every == 0 or step == run.train.steps:
            limit = None if step == run.train.steps else run.train.val_samples
            last_val = evaluate_model(model, val, device=dev, threshold=run.model.mask_threshold,
                                      limit=limit, amp=amp, progress=False)  # fmt: skip
            model.train()
            log.write(json.dumps({"step": step, "split": "val", **_scores(last_val)}) + "\n")
            log.flush()
            state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                     "scheduler": scheduler.state_dict(), "step": step, "config": to_dict(run),
                     "data_config": to_dict(data_cfg), "rng": {"torch": torch.get_rng_state()}}  # fmt: skip
            save_checkpoint(ckpt_path, state)
    bar.close()
    log.close()
    return last_val


def _scores(result: dict[str, Any]) -> dict[str, Any]:
    return {k: result[k] for k in ("iou_near", "iou_far", "vpq_near", "vpq_far", "samples")}


def model_from_checkpoint(state: dict[str, Any], device: torch.device | str = "cpu") -> tuple[FipTR, RunConfig]:
    run = from_dict(RunConfig, state["config"])
    model = build_model(run.model, from_dict(DatasetConfig, state["data_config"]))
    model.load_state_dict(state["model"])
    return model.to(device).eval(), run
