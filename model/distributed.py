"""The processes and devices of a training run: under torchrun (WORLD_SIZE > 1) one rank per
process in a DDP process group (gloo on CPU, nccl on CUDA), each on its own device."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import torch

log = logging.getLogger("animgan.train")


@dataclass
class Dist:
    world: int = 1
    rank: int = 0
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str) -> Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    return Dist(world, dist.get_rank(), int(os.environ.get("LOCAL_RANK", "0")))


def close_distributed() -> None:
    """Wait for every rank (rank 0 writes the last plots and summary after the others finish),
    then close the process group: a rank that exits with gloo's threads still running aborts
    ("terminate called without an active exception"), which torchrun reports as a failure."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def pick_device(name: str, d: Dist) -> torch.device:
    if name.startswith("cuda"):
        if torch.cuda.is_available():
            return torch.device(f"cuda:{d.local_rank}" if d.world > 1 else name)
        log.warning("cuda asked for but not available: training on the CPU")
    return torch.device("cpu")
