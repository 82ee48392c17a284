"""Multi-process training with torch.distributed: the process group that `torchrun` sets up, the per-rank
device, count reductions for the loss normalisers, and batch norm synchronised across ranks.

`torchrun --nproc_per_node N -m fiptr train ...` sets RANK, WORLD_SIZE and LOCAL_RANK; without them everything
here is a no-op and training runs in one process. gloo on CPU, nccl on CUDA.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class Context:
    """Where this process stands: rank 0 of 1 when not launched by torchrun."""

    rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def count_mean(self, count: torch.Tensor) -> torch.Tensor:
        """Mean over ranks of a per-rank count (matched instances, foreground cells), detached.

        Each rank divides its loss sums by this; DistributedDataParallel averages the gradients over ranks, so
        the update equals one process's on the whole global batch, however the batch is split.
        """
        count = count.detach().float()
        if not self.distributed:
            return count
        count = count.clone()
        dist.all_reduce(count)
        return count / self.world_size

    def mean(self, value: torch.Tensor) -> torch.Tensor:
        """Mean over ranks of a detached value (for logging the global loss)."""
        value = value.detach().float().clone()
        if self.distributed:
            dist.all_reduce(value)
            value /= self.world_size
        return value

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()


def init(device: str) -> Context:
    """Join the process group that torchrun describes in the environment (if any) and pick this rank's device.

    `--device cuda` becomes cuda:LOCAL_RANK under torchrun, one GPU per process.
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return Context(device=torch.device(device))
    rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    dev = torch.device(device)
    if dev.type == "cuda":
        dev = torch.device("cuda", local_rank)
        torch.cuda.set_device(dev)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    return Context(rank=rank, world_size=world_size, device=dev)


def shutdown(ctx: Context, *, finished: bool) -> None:
    """Leave the process group. After a finished run the ranks first meet at a barrier, so that none closes its
    connections while a peer still has work in flight on them; after a failure they do not (a peer may never
    come), and torchrun stops the rest."""
    if not (ctx.distributed and dist.is_initialized()):
        return
    if finished:
        dist.barrier()
    dist.destroy_process_group()


class _AllReduceSum(torch.autograd.Function):
    """Sum over ranks with a backward: each rank's input feeds every rank's output, so the gradient of the
    input is the sum over ranks of the output gradients (what torch's deprecated nn.functional.all_reduce did)."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        out = x.clone()
        dist.all_reduce(out)
        return out

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        grad = grad.clone()
        dist.all_reduce(grad)
        return grad


class CPUSyncBatchNorm(nn.BatchNorm2d):
    """BatchNorm2d whose training statistics are taken over every rank's batch, for gloo on CPU.

    torch's SyncBatchNorm runs on GPUs only; this is its forward written with an autograd-aware all_reduce of
    the per-channel sums, so the gradient flows through the shared statistics as it does there.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and dist.is_initialized() and dist.get_world_size() > 1):
            return super().forward(x)
        C = x.shape[1]
        xf = x.float()
        local = torch.cat([xf.sum((0, 2, 3)), (xf * xf).sum((0, 2, 3)), xf.new_tensor([x.numel() / C])])
        total = _AllReduceSum.apply(local)  # sums over ranks, with a backward
        n = total[-1]
        mean = total[:C] / n
        var = (total[C : 2 * C] / n - mean * mean).clamp_min(0.0)
        tracked = self.num_batches_tracked
        if self.track_running_stats and self.running_mean is not None and self.running_var is not None:
            assert tracked is not None
            with torch.no_grad():
                tracked.add_(1)
                m = self.momentum if self.momentum is not None else 1.0 / float(tracked)
                self.running_mean.lerp_(mean.detach(), m)
                self.running_var.lerp_(var.detach() * n / (n - 1).clamp_min(1.0), m)
        y = (xf - mean[:, None, None]) * torch.rsqrt(var + self.eps)[:, None, None]
        if self.affine:
            y = y * self.weight[:, None, None] + self.bias[:, None, None]
        return y.to(x.dtype)


def sync_batchnorm(module: nn.Module, device: torch.device) -> nn.Module:
    """Every BatchNorm2d of `module` synchronised across ranks: torch's SyncBatchNorm on GPU, ours on CPU."""
    if device.type == "cuda":
        return nn.SyncBatchNorm.convert_sync_batchnorm(module)
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d) and not isinstance(child, CPUSyncBatchNorm):
            synced = CPUSyncBatchNorm(child.num_features, child.eps, child.momentum, child.affine,
                                      child.track_running_stats)  # fmt: skip
            # The same Parameter and buffer objects, as torch's convert_sync_batchnorm keeps them: the optimizer,
            # built before this, must go on updating the affine terms the model uses.
            synced.weight, synced.bias = child.weight, child.bias
            synced.running_mean, synced.running_var = child.running_mean, child.running_var
            synced.num_batches_tracked = child.num_batches_tracked
            synced.train(child.training)
            setattr(module, name, synced)
        else:
            sync_batchnorm(child, device)
    return module
