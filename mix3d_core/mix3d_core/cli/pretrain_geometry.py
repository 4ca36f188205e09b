"""`mix3d pretrain-geometry`: train the tiny VGGT on multi-view sim renders (VGGT's own losses plus an
object-centric head on the last-layer patch tokens)."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from mix3d_core.envs import DEFAULT_ENVIRONMENT

_PROG = "mix3d pretrain-geometry"
# flag attribute -> GeometryPretrainConfig field
_FLAGS = {"renders": "renders", "heldout": "heldout", "steps": "steps", "batch_size": "batch_size",
          "lr": "lr", "time_budget": "time_budget_min", "seed": "seed", "precision": "precision"}


def register(sub) -> None:
    p = sub.add_parser(
        "pretrain-geometry", help="train the tiny VGGT on sim renders (checkpoint for the policy's frozen VGGT)",
        description="Renders multi-view scenes in the MuJoCo sim (cached as .npz in --out), trains VGGT with "
                    "camera / depth / point-map supervision plus an object-centric head (per-patch masks and "
                    "centre heatmaps of every sim object, from MuJoCo's segmentation render), evaluates depth "
                    "and object localisation on held-out seeds against trivial baselines, and writes "
                    "model.safetensors + config.json (load_vggt(OUT)), object_head.safetensors + "
                    "object_head.json, metrics.json and depth_predictions.png. "
                    "Precedence: defaults < --config < flags.")
    p.add_argument("--out", required=True, help="output directory (checkpoint, metrics, render cache)")
    p.add_argument("--config", metavar="FILE", help="JSON object of GeometryPretrainConfig fields")
    p.add_argument("--renders", type=int, help="training samples (scene instants; default 256)")
    p.add_argument("--heldout", type=int, help="held-out samples from other sim seeds (default 32)")
    p.add_argument("--steps", type=int, help="optimizer steps (default 1500)")
    p.add_argument("--batch-size", type=int, help="scenes per step (default 4)")
    p.add_argument("--lr", type=float, help="peak AdamW learning rate (default 1e-3)")
    p.add_argument("--time-budget", type=float, metavar="MINUTES",
                   help="stop training after this much wall time; the LR schedule follows the budget")
    p.add_argument("--seed", type=int, help="seed of the model init, batches and sim scenes (default 0)")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--object-weight", type=float, metavar="W",
                   help="weight of the object-centric head's loss (per-patch object masks + centre heatmaps "
                        "on the last-layer patch tokens; default 1.0); 0 trains no object head")
    p.add_argument("--precision", choices=("fp32", "bf16"),
                   help="fp32 (default) or bf16 autocast of the forward (losses in fp32; ~2.6x faster "
                        "on CPUs with AMX)")
    p.add_argument("--no-png", action="store_true", help="skip depth_predictions.png")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--env", default=DEFAULT_ENVIRONMENT,
                   help="environment the scenes come from (a `mix3d.environments` entry point; default 'mujoco')")
    p.set_defaults(func=run)


def build_config(args):
    """GeometryPretrainConfig from --config and flags; ValueError names a bad key or value."""
    from mix3d_core.train.geometry_pretrain import GeometryPretrainConfig, config_from_dict

    data: dict = {}
    if args.config:
        path = Path(args.config)
        if not path.is_file():
            raise ValueError(f"--config {path}: no such file")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"--config {path}: not valid JSON ({err})") from err
        if not isinstance(data, dict):
            raise ValueError(f"--config {path}: must hold a JSON object")
    for flag, key in _FLAGS.items():
        if getattr(args, flag) is not None:
            data[key] = getattr(args, flag)
    if args.object_weight is not None:
        data["loss"] = {**data.get("loss", {}), "object": args.object_weight}
    if args.no_png:
        data["png_samples"] = 0
    return config_from_dict(data) if data else GeometryPretrainConfig.tiny()


def start_run(prog: str, args, build) -> tuple[object, Path] | None:
    """Shared start of the pretraining verbs: (config from `build(args)`, output dir), with torch's
    thread count set; None after printing why the arguments are rejected (nothing is written)."""
    try:
        if args.threads is not None and args.threads <= 0:
            raise ValueError(f"--threads must be > 0, got {args.threads}")
        cfg = build(args)
    except (TypeError, ValueError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"{prog}: --out {out} exists and is not a directory", file=sys.stderr)
        return None
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    return cfg, out


def run(args) -> int:
    started = start_run(_PROG, args, build_config)
    if started is None:
        return 2
    cfg, out = started
    from mix3d_core.train.geometry_pretrain import pretrain_geometry

    metrics = pretrain_geometry(cfg, out, progress=not args.quiet, environment=args.env).metrics
    d = metrics["heldout"]["depth"]
    print(f"held-out depth abs-rel {d['model']['abs_rel']:.4f} (baselines: per-image mean "
          f"{d['per_image_mean']['abs_rel']:.4f}, train mean {d['train_mean']['abs_rel']:.4f}, "
          f"train mean map {d['train_mean_map']['abs_rel']:.4f}); RMSE {d['model']['rmse_m']:.4f} m; "
          f"{metrics['train']['steps']} steps ({metrics['train']['stopped_by']})")
    obj = metrics["heldout"].get("objects")
    if obj is not None:
        xy, iou = obj["centre_xy_err_cm"], obj["mask_soft_iou"]
        if xy["model"]["count"]:
            print(f"held-out object centre x/y error {xy['model']['mean']:.2f} cm (baseline: train-mean x/y "
                  f"{xy['train_mean_xy']['mean']:.2f} cm) over {xy['model']['count']} objects in view "
                  f"{obj['view']}; patch-mask soft IoU {iou['model']['mean']:.3f} (train-mean map "
                  f"{iou['train_mean_map']['mean']:.3f})")
        else:
            print("held-out object metrics: no object present in the evaluated view")
    print(f"checkpoint: {out} (load_vggt); metrics: {out / 'metrics.json'}")
    return 0
