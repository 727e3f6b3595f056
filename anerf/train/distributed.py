"""Several processes, one training run: ``torchrun --nproc_per_node N`` (gloo on CPU, NCCL on CUDA).

The scheme (the same for ``anerf fit`` and ``anerf train``):

* every rank holds the same models (rank 0's initial weights are broadcast) and the same
  ``torch.Generator`` state, so every rank draws the same **global** batch (ray indices, latent
  codes, poses, patch grids) and keeps its own contiguous slice ``[r * B / N, (r + 1) * B / N)``;
* after each backward pass the gradients are averaged over the ranks (an all-reduce, exactly
  what ``DistributedDataParallel`` does: per-rank losses are means over equal slices, so the
  average is the gradient of the global-batch mean). The all-reduce is explicit rather than
  through the ``DistributedDataParallel`` wrapper because the generator is called through
  ``render`` (not ``forward``) and the R1 penalty differentiates twice, neither of which the
  wrapper's forward hooks see;
* optimiser steps, EMA updates and occupancy-grid updates then run identically on every rank
  (same gradients, same random numbers), so the replicas never drift apart;
* only rank 0 writes logs, samples and checkpoints; checkpoints hold plain (unwrapped) state,
  so a checkpoint written by N ranks loads in 1 and vice versa.

Global batch and learning rate: the batch in the config is the global batch (``N`` ranks
each process ``B / N``, ``B`` must be divisible by ``N``); with the same global batch the
learning rate stays as it is and the run matches a single-process run up to float rounding.
To use more GPUs for a *larger* batch, raise the batch and scale the learning rate linearly
(Goyal et al. 2017) or by the square root for Adam-type optimisers.
"""

from __future__ import annotations

import atexit
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn

__all__ = ["DistInfo", "init_distributed", "check_device", "shutdown_distributed", "rank_slice", "average_gradients",
           "broadcast_module", "all_reduce_mean", "is_main_process"]


@dataclass(frozen=True)
class DistInfo:
    """Where this process sits in the run."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str | torch.device = "cpu") -> DistInfo:
    """Join the process group when launched by ``torchrun`` (``WORLD_SIZE > 1``); else a single process.

    ``device="cuda"`` picks ``cuda:LOCAL_RANK`` and NCCL; CPU uses gloo.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    device = torch.device(device)
    check_device(device)
    if world <= 1:
        return DistInfo(device=device)
    rank = int(os.environ["RANK"])
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if device.type == "cuda":
        device = torch.device("cuda", local_rank)
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
        # A process that exits with the group alive leaves gloo's worker threads to the interpreter's
        # teardown, which aborts now and then ("terminate called without an active exception",
        # exit -6, seen in the 2-rank resume test); destroying it at exit, while Python is still
        # whole, avoids that on every exit path (return, exception, SIGTERM checkpoint-and-stop).
        atexit.register(_destroy_at_exit)
    return DistInfo(rank=rank, world_size=world, local_rank=local_rank, device=device)


def check_device(device: torch.device) -> None:
    """Raise ``ValueError`` naming ``--device`` when it names CUDA and this torch cannot reach a CUDA device
    (torch itself fails with an ``AssertionError`` at the first tensor moved there)."""
    if device.type != "cuda":
        return
    if not torch.cuda.is_available():
        reason = "this torch is built without CUDA" if torch.version.cuda is None else "no CUDA device is visible"
        raise ValueError(f"--device {device}: {reason}; use --device cpu (or auto)")
    if device.index is not None and device.index >= torch.cuda.device_count():
        raise ValueError(f"--device {device}: there are only {torch.cuda.device_count()} CUDA devices")


def _destroy_at_exit() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def shutdown_distributed(info: DistInfo) -> None:
    """Leave the process group at the end of a job: a barrier first, so that no rank tears down gloo's
    connections while another still finishes (rank 0's final renders and checkpoint), then destroy it."""
    if info.enabled and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def is_main_process() -> bool:
    return not dist.is_initialized() or dist.get_rank() == 0


def rank_slice(n: int, info: DistInfo) -> slice:
    """This rank's slice of a global batch of ``n`` (``n`` divisible by the world size)."""
    if n % info.world_size:
        raise ValueError(f"the global batch ({n}) must be divisible by the number of processes ({info.world_size})")
    per = n // info.world_size
    return slice(info.rank * per, (info.rank + 1) * per)


def average_gradients(module: nn.Module, info: DistInfo) -> None:
    """All-reduce and average the gradients of ``module`` over the ranks (missing grads count as 0)."""
    if not info.enabled:
        return
    params = [p for p in module.parameters() if p.requires_grad]
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads])  # one collective instead of one per tensor
    dist.all_reduce(flat)
    flat /= info.world_size
    offset = 0
    for p, g in zip(params, grads):
        n = g.numel()
        p.grad = flat[offset:offset + n].view_as(p).clone()
        offset += n


def broadcast_module(module: nn.Module, info: DistInfo) -> None:
    """Copy rank 0's parameters and buffers to every rank."""
    if not info.enabled:
        return
    with torch.no_grad():
        for t in list(module.parameters()) + list(module.buffers()):
            dist.broadcast(t.data, src=0)


def all_reduce_mean(value: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Mean of a tensor over the ranks (for logging)."""
    if not info.enabled:
        return value
    v = value.detach().clone()
    dist.all_reduce(v)
    return v / info.world_size
