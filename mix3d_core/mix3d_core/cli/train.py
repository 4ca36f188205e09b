"""`mix3d train`: train a policy on episode bags (also under `torchrun` for DDP)."""
from __future__ import annotations

def register(sub) -> None:
    p = sub.add_parser("train", help="train a VLA policy on episode bags (resumable; torchrun = DDP)",
                       description="Config precedence: preset file < --config files < --set < flags. "
                                   "Under torchrun the same command trains with DDP.")
    add_config_args(p)
    p.add_argument("--out", help="checkpoint directory (written and overwritten during training)")
    p.add_argument("--max-steps", type=int, help="stop after this many optimizer steps")
    p.add_argument("--time-budget", type=float, metavar="MINUTES",
                   help="stop (and checkpoint) after this much wall time")
    p.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    p.add_argument("--init-from", metavar="DIR",
                   help="warm start: begin a fresh run (own config, optimizer, schedule) with the weights of "
                        "this policy checkpoint; its tensors must fit the new config, tensors it lacks keep "
                        "their init (e.g. after turning on policy.geo_objects_lift)")
    p.add_argument("--print-config", action="store_true", help="print the merged config and exit")
    p.set_defaults(func=run)


def add_config_args(p) -> None:
    """The arguments that make a TrainConfig (shared with `mix3d cache-features`)."""
    p.add_argument("--preset", default="tiny", help="policy + training preset (tiny, full)")
    p.add_argument("--fusion", help="fusion scheme name (default: the preset's, gated)")
    p.add_argument("--data", nargs="+", metavar="DIR",
                   help="folder(s) of episode bags, or bags; several collections train as one dataset")
    p.add_argument("--config", action="append", default=[], metavar="FILE",
                   help="YAML/JSON file of train-config keys (repeatable; later files win)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override one config key, e.g. --set lr_expert=3e-4 --set policy.style=pi "
                        "--set policy.mllm.model_dir=DIR "
                        "(frozen features: --set freeze_mllm=true --set feature_cache=true)")
    p.add_argument("--vggt", dest="vggt_checkpoint", help="frozen VGGT checkpoint directory")
    p.add_argument("--cameras-from-data", action="store_true",
                   help="set policy.camera_names to the cameras every bag of --data records "
                        "(primary first), e.g. after import-lerobot of a dataset with other camera names")


def config_from_args(args):
    """TrainConfig from `add_config_args` arguments (+ train's own flags when present)."""
    from mix3d_core.train.config import load_config, parse_set

    overrides = parse_set(args.overrides)
    for flag, key in (("fusion", "policy.fusion"), ("data", "data"), ("out", "out"),
                      ("max_steps", "max_steps"), ("time_budget", "time_budget_min"),
                      ("vggt_checkpoint", "policy.vggt_path"), ("init_from", "init_from")):
        if getattr(args, flag, None) is not None:
            overrides[key] = getattr(args, flag)
    cfg = load_config(args.preset, files=args.config, overrides=overrides, overrides_source="command line")
    if getattr(args, "cameras_from_data", False) and cfg.data:
        import logging

        from mix3d_core.data.dataset import dataset_cameras

        overrides["policy.camera_names"] = list(dataset_cameras(cfg.data))
        logging.getLogger(__name__).info("cameras from the data: %s", overrides["policy.camera_names"])
        cfg = load_config(args.preset, files=args.config, overrides=overrides, overrides_source="command line")
    return cfg


def run(args) -> int:
    import yaml

    # bad input (ConfigError, a missing file, a checkpoint already in --out) propagates: `mix3d`
    # reports it as one line with exit status 2 (cli/main.py)
    cfg = config_from_args(args)
    if args.print_config:
        print(yaml.safe_dump(cfg.to_dict(), sort_keys=False))
        return 0
    from mix3d_core.train.run import run_training

    result = run_training(cfg, resume=args.resume)
    import os

    if os.environ.get("RANK", "0") == "0":  # under torchrun only rank 0 reports
        print(f"trained to step {result.step} ({result.stopped_by}); checkpoint: {result.checkpoint}")
    return 0
