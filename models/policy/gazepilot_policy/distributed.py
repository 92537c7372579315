"""PPO across processes: `torchrun --nproc-per-node N -m gazepilot_policy.train ...`.

Each process steps its own environments (its own seeds) and skrl's PPO averages the gradients of
every minibatch across processes (``Model.reduce_parameters``) after broadcasting rank 0's
weights at the start, so all ranks hold the same networks. On CPUs the processes talk over gloo,
on GPUs over NCCL.

skrl 2.1.1 joins the process group itself as soon as it is imported under torchrun, always with
NCCL and a CUDA device, which a CPU machine does not have. `setup()` therefore imports skrl with
``WORLD_SIZE`` hidden, joins the group itself with the backend the device needs and then tells
skrl's config (its private fields: the public ones are read-only). Call it before anything
imports skrl.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Rank:
    """This process's place among `world` processes (rank 0 logs, saves and exports)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world > 1


def setup(device: str = "cpu") -> Rank:
    """Joins torchrun's process group when there is one (``WORLD_SIZE`` > 1)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Rank()
    if "skrl" in sys.modules:
        raise RuntimeError("distributed.setup() must run before skrl is imported")
    os.environ["WORLD_SIZE"] = "1"
    try:
        import skrl
    finally:
        os.environ["WORLD_SIZE"] = str(world)
    backend = "nccl" if device.startswith("cuda") else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend)
    rank = dist.get_rank()
    skrl_torch = skrl.config.torch
    skrl_torch._rank = rank
    skrl_torch._local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    skrl_torch._world_size = world
    skrl_torch._is_distributed = True
    if backend == "nccl":
        torch.cuda.set_device(skrl_torch._local_rank)
    return Rank(rank, world)


def any_rank(flag: bool, rank: Rank) -> bool:
    """Whether `flag` holds on any process (every process must call it): so that all stop
    after the same update, whatever each one's clock says."""
    if not rank.distributed:
        return flag
    value = torch.tensor([1.0 if flag else 0.0])
    dist.all_reduce(value, op=dist.ReduceOp.MAX)
    return bool(value.item() > 0)


def teardown(rank: Rank) -> None:
    """Leaves the process group once every process has reached here: a rank that left while
    its peer still talked to it made gloo abort that peer at exit (SIGABRT, seen 1 run in 6)."""
    if rank.distributed and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
