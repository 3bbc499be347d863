"""Where and how a learning job runs: the device (:func:`pick_device`), the CPU threads torch
uses (:func:`set_cpu_threads`), the processes torchrun starts (:class:`Dist`,
:func:`init_distributed`, :func:`end_distributed`) and the mixed precision of a CUDA forward pass
(:func:`autocast`)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch

from teeter.learn.trainconfig import TrainError


@dataclass(frozen=True)
class Dist:
    """Which process of how many this is (torchrun's rank and world size); each reads its part."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def set_cpu_threads(threads: int | None) -> int:
    """Use ``threads`` torch threads (default 1) and return it.

    On a 2-core machine shared with other jobs, two OpenMP threads that wait on each other ran a
    towernet step 10-20x slower than one thread (benchmarks/bench_models.py); one thread per
    process is also what several torchrun ranks want.
    """
    n = threads or 1
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return n


DEVICE_TYPES = ("cpu", "cuda", "mps")


def pick_device(name: str = "auto") -> torch.device:
    """cuda if present, else Apple mps, else cpu; or the one asked for (TrainError, one line, for a
    device that is not one of these or is not there)."""
    if name != "auto":
        try:
            device = torch.device(name)
        except (RuntimeError, TypeError, ValueError):
            device = None
        if device is None or device.type not in DEVICE_TYPES:
            raise TrainError(f"`device` must be auto, cpu, cuda, cuda:N or mps, got {name!r}")
        if device.type == "cuda" and not torch.cuda.is_available():
            raise TrainError(
                "`device=cuda` asked for but no CUDA GPU is visible; use `device=auto` or `device=cpu`"
            )
        if device.type == "cuda" and (device.index or 0) >= torch.cuda.device_count():
            raise TrainError(f"`device={name}`: this machine has {torch.cuda.device_count()} CUDA GPU(s)")
        mps = getattr(torch.backends, "mps", None)
        if device.type == "mps" and not (mps is not None and mps.is_available()):
            raise TrainError("`device=mps` asked for but Apple's MPS is not available; use `device=auto`")
        return device
    if torch.cuda.is_available():
        return torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
        return torch.device("mps")
    return torch.device("cpu")


def init_distributed(device: torch.device) -> Dist:
    """Join the process group torchrun describes in the environment (a no-op without torchrun)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    import torch.distributed as dist

    if device.type == "cuda":
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return Dist(dist.get_rank(), dist.get_world_size())


def end_distributed() -> None:
    """Leave the process group, if any, before the process exits.

    A process that exits with its gloo group alive can abort in interpreter shutdown
    (pytorch/pytorch#179291). The group outlives each :func:`teeter.learn.training.train` call, so that
    several runs in one torchrun process share it; the command line ends it once, at the end. Whatever
    still holds the group (a DistributedDataParallel wrapper left in a reference cycle) is collected
    first, and every rank waits for the others, so no rank tears its connections down while a peer
    still uses them; a rank that was seen to abort at exit once in about 50 two-rank runs under load
    (``terminate called without an active exception``) did so with neither.
    """
    import gc

    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        gc.collect()
        dist.barrier()
        dist.destroy_process_group()
        gc.collect()


def autocast(device: torch.device) -> Any:
    """bfloat16 (float16 where the GPU lacks it) autocast on CUDA; a no-op context elsewhere."""
    if device.type == "cuda":
        dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        return torch.autocast("cuda", dtype=dtype)
    return torch.autocast("cpu", enabled=False)
