"""Process-group setup for ``torchrun`` (DDP: gloo on CPU, nccl on CUDA) and the optional
DeepSpeed ZeRO-2 engine, plus the per-rank sampler that makes N processes see exactly the
global batch one process would see.
"""
from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DistInfo:
    mode: str            # "none" | "ddp" | "deepspeed"
    rank: int
    local_rank: int
    world_size: int
    device: torch.device
    backend: str | None

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _pick_device(local_rank: int) -> torch.device:
    if torch.cuda.is_available():
        torch.cuda.set_device(local_rank)
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


def setup(mode: str = "auto") -> DistInfo:
    """Initialise from torchrun's environment (RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR/PORT)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if mode == "auto":
        mode = "ddp" if world > 1 else "none"
    if mode == "ddp" and world == 1 and not dist.is_initialized():
        mode = "none"  # a one-process "DDP" run is a plain run
    device = _pick_device(local_rank)
    if mode == "deepspeed":
        deepspeed = require_deepspeed()
        deepspeed.init_distributed(dist_backend="nccl" if device.type == "cuda" else "gloo")
        return DistInfo("deepspeed", dist.get_rank(), local_rank, dist.get_world_size(), device,
                        dist.get_backend())
    if mode == "none":
        return DistInfo("none", 0, 0, 1, device, None)
    backend = "nccl" if device.type == "cuda" else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    info = DistInfo("ddp", dist.get_rank(), local_rank, dist.get_world_size(), device,
                    dist.get_backend())
    logger.info("DDP rank %d/%d on %s (%s)", info.rank, info.world_size, device, backend)
    return info


def teardown(info: DistInfo) -> None:
    if info.mode != "none" and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


def require_deepspeed():
    try:
        import deepspeed  # noqa: PLC0415 - optional dependency, imported only when asked for
    except ImportError as exc:
        raise RuntimeError(
            "distributed=deepspeed was requested but the 'deepspeed' package is not installed "
            f"({exc}); install it on the GPU machine (pip install deepspeed) or use "
            "distributed=ddp (the default under torchrun)") from None
    return deepspeed


def load_deepspeed_config(path: str, *, batch_size: int, world_size: int, grad_clip: float,
                          bf16: bool) -> dict:
    """The ZeRO-2 JSON with the batch, clipping and precision fields filled from the train config,
    so the two cannot disagree."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"deepspeed_config {p} does not exist")
    cfg = json.loads(p.read_text())
    cfg["train_micro_batch_size_per_gpu"] = batch_size
    cfg["gradient_accumulation_steps"] = 1
    cfg["train_batch_size"] = batch_size * world_size
    cfg["gradient_clipping"] = grad_clip
    cfg["bf16"] = {"enabled": bool(bf16)}
    return cfg


def wrap_ddp(module: nn.Module, info: DistInfo, *, find_unused: bool) -> nn.Module:
    if info.mode != "ddp":
        return module
    ids = [info.device.index] if info.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(module, device_ids=ids,
                                               find_unused_parameters=find_unused)


def all_reduce_sum(values: dict[str, float], info: DistInfo) -> dict[str, float]:
    """Sum of each scalar over ranks (identity in a single process). Every rank must pass the
    same keys, in any order."""
    if info.mode == "none" or not values:
        return dict(values)
    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64,
                     device=info.device if info.backend == "nccl" else "cpu")
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return {k: float(v) for k, v in zip(keys, t.tolist())}


def all_reduce_mean(values: dict[str, float], info: DistInfo) -> dict[str, float]:
    return {k: v / info.world_size for k, v in all_reduce_sum(values, info).items()}


def broadcast_flag(flag: bool, info: DistInfo) -> bool:
    """Rank 0's decision (e.g. "time budget spent") for every rank, so all stop together."""
    if info.mode == "none":
        return flag
    t = torch.tensor([1 if flag else 0], device=info.device if info.backend == "nccl" else "cpu")
    dist.broadcast(t, src=0)
    return bool(t.item())


class GlobalBatchSampler(torch.utils.data.Sampler[int]):
    """Shuffled indices, one epoch after another, this rank's slice of every global batch.

    Global batch k of epoch e is ``perm_e[k*G:(k+1)*G]`` with G = batch_size * world_size; rank r
    takes the r-th contiguous block of it. So the union over ranks equals what one process with
    batch G would draw, which makes multi-process runs comparable with single-process ones.
    ``start_batch`` skips batches already trained on (resuming mid-epoch) without loading them.
    """

    def __init__(self, n: int, *, batch_size: int, rank: int = 0, world_size: int = 1,
                 seed: int = 0, start_batch: int = 0) -> None:
        if n < batch_size * world_size:
            raise ValueError(f"dataset has {n} samples, fewer than one global batch "
                             f"({batch_size} x {world_size} processes)")
        self.n, self.b, self.rank, self.world = n, batch_size, rank, world_size
        self.seed, self.start_batch = seed, start_batch
        self.per_epoch = n // (batch_size * world_size)

    def __iter__(self):
        g_size = self.b * self.world
        k = self.start_batch
        while True:
            epoch, within = divmod(k, self.per_epoch)
            gen = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
            perm = torch.randperm(self.n, generator=gen).tolist()
            for j in range(within, self.per_epoch):
                lo = j * g_size + self.rank * self.b
                yield from perm[lo:lo + self.b]
            k = (epoch + 1) * self.per_epoch

    def __len__(self) -> int:  # infinite stream; len is one epoch for tools that ask
        return self.per_epoch * self.b
