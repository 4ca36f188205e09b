"""Training: `mix3d train` (policy) and `mix3d collect` (expert demos to bags); the pretraining
stages live in `mix3d_core.pretrain` and reuse `optim`.

- `config`: TrainConfig + YAML/JSON files + ``key=value`` overrides (errors name the key)
- `optim`: AdamW with named LR groups (MLLM vs expert+fusion), warm-up + cosine by step or run fraction
- `distributed`: torchrun DDP (gloo/nccl), optional DeepSpeed ZeRO-2, global-batch sampler
- `trainer`: the loop (validation, checkpoints, resume, time budget); `run`: config -> checkpoint

The config names below load on first use, so that `import mix3d_core.train.optim` (a pretraining
stage) does not build the policy's config tree and everything it imports.
"""
from __future__ import annotations

import importlib

__all__ = ["ConfigError", "TrainConfig", "load_config", "parse_set"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module("mix3d_core.train.config"), name)
    raise AttributeError(f"module 'mix3d_core.train' has no attribute {name!r}")
