"""Multi-process data-parallel training (`torchrun`): process group set-up and batch norm over the
global batch.

`torchrun --nproc-per-node N -m trtm_bench.cli train ...` starts N processes of the same entry point;
each sees RANK / WORLD_SIZE / MASTER_ADDR in its environment. The processes share one global batch:
each takes a slice, gradients are averaged by DistributedDataParallel, and batch norm uses the
statistics of the whole global batch, so N processes compute what one process computes on that batch.
Gloo runs on the CPU, NCCL on CUDA devices.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class Context:
    """Where this process stands in a (possibly single-process) run."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world > 1

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()

    def all_sum(self, values: list[float], device: str | torch.device = "cpu") -> list[float]:
        """Sums of `values` over all processes (the values themselves in a single process)."""
        if not self.distributed:
            return list(values)
        t = torch.tensor(values, dtype=torch.float64, device=device)
        dist.all_reduce(t)
        return t.tolist()


def setup(device: str = "cpu") -> Context:
    """Join the process group that `torchrun` describes in the environment (no-op without one).

    A process group already initialised by the caller is used as it is.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Context()
    if not dist.is_initialized():
        backend = "nccl" if str(device).startswith("cuda") else "gloo"
        dist.init_process_group(backend=backend)
    return Context(rank=dist.get_rank(), world=dist.get_world_size())


def rank_device(device: str) -> str:
    """The device of this process: `cuda` becomes `cuda:<LOCAL_RANK>` under torchrun."""
    if device == "cuda" and "LOCAL_RANK" in os.environ:
        return f"cuda:{int(os.environ['LOCAL_RANK'])}"
    return device


class GlobalBatchNorm2d(nn.BatchNorm2d):
    """Batch norm whose training statistics are those of the global batch across all processes.

    Per-channel sums, squared sums and counts are all-reduced (with gradients, through
    `torch.distributed.nn`), so the output and the running statistics equal those of one process
    that sees the whole global batch. Outside a process group it is `nn.BatchNorm2d`.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1):
            return super().forward(x)
        from torch.distributed.nn.functional import all_reduce

        c = x.shape[1]
        # Sums in float64: E[x^2] - E[x]^2 in float32 loses the variance of near-constant channels.
        xd = x.double()
        local = torch.cat([xd.sum(dim=(0, 2, 3)), (xd * xd).sum(dim=(0, 2, 3)),
                           xd.new_full((1,), float(x.numel() // c))])
        total = all_reduce(local)
        s, ss, n = total[:c], total[c:2 * c], total[2 * c]
        mean64 = s / n
        var64 = (ss / n - mean64 * mean64).clamp_min(0.0)
        mean, var = mean64.to(x.dtype), var64.to(x.dtype)
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                m = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
                self.running_mean.mul_(1 - m).add_(m * mean.detach())
                self.running_var.mul_(1 - m).add_(m * var.detach() * n / (n - 1).clamp_min(1.0))
        y = (x - mean[None, :, None, None]) / torch.sqrt(var[None, :, None, None] + self.eps)
        if self.affine:
            y = y * self.weight[None, :, None, None] + self.bias[None, :, None, None]
        return y


def global_batch_norm(module: nn.Module) -> nn.Module:
    """Replace every `nn.BatchNorm2d` in `module` by a `GlobalBatchNorm2d` with the same state (in place)."""
    for name, child in module.named_children():
        if type(child) is nn.BatchNorm2d:
            new = GlobalBatchNorm2d(child.num_features, child.eps, child.momentum, child.affine,
                                    child.track_running_stats)
            new.load_state_dict(child.state_dict())
            setattr(module, name, new)
        else:
            global_batch_norm(child)
    return module
