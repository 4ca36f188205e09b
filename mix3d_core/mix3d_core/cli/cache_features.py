"""`mix3d cache-features`: compute the frozen VGGT tokens (and frozen-MLLM states) of every
recorded frame once, next to the data, for `mix3d train --set feature_cache=true`.

Takes the same arguments as `mix3d train` and builds the policy exactly as training would, so
the cache's hash is the one training looks for. `--shard i/n` splits the bags over n processes.
"""
from __future__ import annotations

import json
import sys


def register(sub) -> None:
    from mix3d_core.cli.train import add_config_args

    p = sub.add_parser("cache-features",
                       help="cache frozen VGGT tokens / frozen-MLLM states of episode bags for training",
                       description="Same config arguments as `mix3d train`. Caches VGGT tokens when the "
                                   "fusion uses VGGT, and MLLM states when freeze_mllm=true.")
    add_config_args(p)
    p.add_argument("--ckpt", help="take the backbones from this policy checkpoint instead of "
                                  "building the policy from the config")
    p.add_argument("--kinds", nargs="+", choices=("vggt", "mllm"),
                   help="what to cache (default: vggt if the fusion uses it, mllm if freeze_mllm)")
    p.add_argument("--shard", default="0/1", metavar="I/N",
                   help="this process builds bags I, I+N, ... (run N processes with I = 0..N-1)")
    p.add_argument("--batch-size", type=int, default=16, help="frames per backbone forward")
    p.add_argument("--device", help="cuda / cpu (default: cuda if available)")
    p.add_argument("--threads", type=int, help="torch CPU threads of this process")
    p.add_argument("--rebuild", action="store_true", help="recompute shards that already exist")
    p.add_argument("--prune-stale", action="store_true",
                   help="delete caches of other hashes (older VGGT / MLLM / preprocessing)")
    p.set_defaults(func=run)


def run(args) -> int:
    from mix3d_core.cli.train import config_from_args
    from mix3d_core.train.config import ConfigError

    try:
        cfg = config_from_args(args)
        if not cfg.data:
            raise ConfigError("cache-features: --data (a directory of episode bags) is required")
        from mix3d_core.data.feature_cache_build import build_feature_cache, parse_shard

        shard = parse_shard(args.shard)
    except ConfigError as exc:
        print(f"mix3d cache-features: {exc}", file=sys.stderr)
        return 2
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    from mix3d_core.data.feature_cache_data import training_kinds

    try:
        if args.ckpt:
            from mix3d_core.policy import VLAPolicy

            policy = VLAPolicy.from_pretrained(args.ckpt)
        else:
            from mix3d_core.train.run import build_policy

            torch.manual_seed(cfg.seed)  # as run_training: a tiny MLLM built in code is seeded
            policy = build_policy(cfg)
        kinds = tuple(args.kinds) if args.kinds else training_kinds(policy, cfg.freeze_mllm)
        if not kinds:
            raise ConfigError(f"fusion '{policy.config.fusion}' with a fine-tuned MLLM has no frozen "
                              f"features to cache (add --set freeze_mllm=true for the MLLM states)")
        report = build_feature_cache(policy, list(cfg.data), kinds, batch_size=args.batch_size,
                                     rebuild=args.rebuild, shard=shard, device=args.device,
                                     prune=args.prune_stale)
    except (ConfigError, FileNotFoundError) as exc:
        print(f"mix3d cache-features: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=1))
    return 0
