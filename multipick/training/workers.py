"""The rollout workers of a run: rank, device and process group (``gloo`` on CPU, ``nccl`` on CUDA)."""

from __future__ import annotations

import os

import torch
import torch.distributed as dist


class Workers:
    """Where this process stands among the rollout workers (from the launcher's environment).

    Attributes:
        rank, local_rank, world_size: As ``torchrun`` sets them (0, 0, 1 in a single process).
    """

    def __init__(self):
        self.world_size = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))

    @property
    def distributed(self) -> bool:
        """More than one worker."""
        return self.world_size > 1

    def device(self, requested: str) -> str:
        """This worker's device: ``cuda:<local rank>`` for a CUDA run, else as requested."""
        if torch.device(requested).type == "cuda" and self.distributed:
            return f"cuda:{self.local_rank}"
        return requested

    def start(self, device: str) -> None:
        """Joins the process group: ``nccl`` for CUDA workers, ``gloo`` for CPU workers."""
        if not self.distributed or dist.is_initialized():
            return
        cuda = torch.device(device).type == "cuda"
        if cuda:
            torch.cuda.set_device(torch.device(device))
        dist.init_process_group(backend="nccl" if cuda else "gloo", rank=self.rank, world_size=self.world_size)

    def any(self, flag: bool, device: str) -> bool:
        """True on every worker when ``flag`` is true on any (all workers must call it together)."""
        if not self.distributed:
            return flag
        value = torch.tensor([1.0 if flag else 0.0], device=device)
        dist.all_reduce(value, op=dist.ReduceOp.MAX)
        return bool(value.item() > 0)

    def sum(self, values: torch.Tensor) -> torch.Tensor:
        """Element-wise sum over the workers."""
        if not self.distributed:
            return values
        values = values.clone()
        dist.all_reduce(values)
        return values
