"""Training: `mix3d train` (policy), `mix3d collect` (expert demos to bags) and
`mix3d pretrain-geometry` (tiny VGGT on sim renders).

- `config`: TrainConfig + YAML/JSON files + ``key=value`` overrides (errors name the key)
- `optim`: AdamW with MLLM vs expert+fusion LRs, warm-up + cosine
- `distributed`: torchrun DDP (gloo/nccl), optional DeepSpeed ZeRO-2, global-batch sampler
- `trainer`: the loop (validation, checkpoints, resume, time budget); `run`: config -> checkpoint
"""
from mix3d_core.train.config import ConfigError, TrainConfig, load_config, parse_set

__all__ = ["ConfigError", "TrainConfig", "load_config", "parse_set"]
