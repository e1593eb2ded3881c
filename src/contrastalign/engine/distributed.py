"""DDP through torchrun: detection from the environment, rank-0 I/O, gathering, teardown.

Launch (nanoGPT-style: torchrun sets RANK / LOCAL_RANK / WORLD_SIZE)::

    torchrun --standalone --nproc_per_node=8 -m contrastalign.cli.train data=nuscenes data.root=/data/nuscenes

gloo is used on CPU, nccl on GPU. A failing rank raises and exits without joining any further
collective (``destroy(barrier=False)``); torchrun's agent then stops the other ranks, so the job
ends with a non-zero status instead of hanging until the process-group timeout.
"""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = [
    "DistInfo",
    "init_distributed",
    "destroy",
    "is_main",
    "barrier",
    "all_gather_objects",
    "broadcast_object",
    "broadcast_module_state",
    "world_size",
    "rank",
]


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    local_rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def rank() -> int:
    return dist.get_rank() if dist.is_available() and dist.is_initialized() else 0


def world_size() -> int:
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


def is_main() -> bool:
    return rank() == 0


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> cuda:<local_rank> if available, else cpu; otherwise the named device."""
    if name == "auto":
        return torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(
            f"device={name} requested but CUDA is not available; use device=cpu or device=auto"
        )
    if dev.type == "cuda" and dev.index is None:
        dev = torch.device(f"cuda:{local_rank}")
    return dev


def init_distributed(device: str = "auto", timeout_s: float = 600.0) -> DistInfo:
    """Initialise the process group if launched by torchrun (``WORLD_SIZE > 1``)."""
    ws = int(os.environ.get("WORLD_SIZE", "1"))
    rk = int(os.environ.get("RANK", "0"))
    lr = int(os.environ.get("LOCAL_RANK", "0"))
    dev = resolve_device(device, lr)
    if ws > 1 and not dist.is_initialized():
        backend = "nccl" if dev.type == "cuda" else "gloo"
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        dist.init_process_group(backend=backend, timeout=datetime.timedelta(seconds=timeout_s))
    return DistInfo(rank=rk, local_rank=lr, world_size=ws, device=dev)


def barrier() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.barrier()


def all_gather_objects(obj):
    """List of ``obj`` from every rank (rank order); ``[obj]`` when not distributed."""
    if not (dist.is_available() and dist.is_initialized()):
        return [obj]
    out = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def broadcast_object(obj, src: int = 0):
    """``obj`` as held by rank ``src`` (every rank must call this); ``obj`` when not distributed."""
    if not (dist.is_available() and dist.is_initialized()):
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=src)
    return box[0]


@torch.no_grad()
def broadcast_module_state(module: torch.nn.Module, src: int = 0) -> None:
    """Copy rank ``src``'s parameters and buffers into every rank's ``module``, in place.

    DDP keeps parameters equal, but each rank updates its own BatchNorm running statistics in
    its last forward; without this, ranks would evaluate their shards with different models
    (and differently from the checkpoint, which holds rank 0's)."""
    if not (dist.is_available() and dist.is_initialized()):
        return
    for t in list(module.parameters()) + list(module.buffers()):
        dist.broadcast(t.data, src=src)


def destroy(barrier: bool = True) -> None:
    """Destroy the process group (call after freeing DDP objects).

    ``barrier=True`` (a clean finish) first waits for every rank. After a failure pass
    ``barrier=False``: the other ranks may be blocked in a collective this rank will never
    join, so waiting for them would hang until the process-group timeout."""
    if dist.is_available() and dist.is_initialized():
        try:
            if barrier:
                dist.barrier()
        finally:
            dist.destroy_process_group()
