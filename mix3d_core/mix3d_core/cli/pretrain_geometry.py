"""`mix3d pretrain-geometry`: train the tiny VGGT on multi-view sim renders (VGGT's own losses plus an
object-centric head on the last-layer patch tokens)."""
from __future__ import annotations

import sys
from pathlib import Path

from .pretrain_common import LOOP_FLAGS, add_loop_arguments, add_run_arguments, flag_values, start_run

_PROG = "mix3d pretrain-geometry"
# flag attribute -> GeometryPretrainConfig field
_FLAGS = {"renders": "renders", **LOOP_FLAGS, "precision": "precision", "dense_every": "dense_every",
          "init": "init_from"}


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
    add_loop_arguments(p, heldout_help="held-out samples from other sim seeds (default 32)", batch_default=4,
                       seed_help="seed of the model init, batches and sim scenes (default 0)")
    p.add_argument("--object-weight", type=float, metavar="W",
                   help="weight of the object-centric head's loss (per-patch object masks + centre heatmaps "
                        "on the last-layer patch tokens; default 1.0); 0 trains no object head")
    p.add_argument("--precision", choices=("fp32", "bf16"),
                   help="fp32 (default) or bf16 autocast of the forward (losses in fp32). Only on CPUs with "
                        "AMX (lscpu flag amx_bf16: ~2.6x faster); without it bf16 is emulated and ~2x slower")
    p.add_argument("--dense-every", type=int, metavar="K",
                   help="run the depth and point-map heads (full-resolution DPT, most of a step's cost) on "
                        "every K-th step only; the aggregator, camera and object heads train every step "
                        "(default 1 = every step)")
    p.add_argument("--init", metavar="DIR",
                   help="start from this pretrain-geometry checkpoint (VGGT weights, and its object head "
                        "when present) instead of a random init")
    p.add_argument("--lift-only", action="store_true",
                   help="train nothing: fit the object lift (the head's soft-argmax -> each object's world "
                        "position, what PolicyConfig.geo_objects_lift reads) of the finished checkpoint in "
                        "--out from its pretrain_config.json and render caches, and write "
                        "object_lift.safetensors/.json there (a checkpoint made before the lift existed)")
    p.add_argument("--no-png", action="store_true", help="skip depth_predictions.png")
    add_run_arguments(p)
    p.set_defaults(func=run)


def build_config(args):
    """GeometryPretrainConfig from --config and flags; ValueError names a bad key or value."""
    from mix3d_core.dataclass_dict import read_json_object
    from mix3d_core.pretrain.geometry_config import GeometryPretrainConfig

    data: dict = {}
    if args.config:
        path = Path(args.config)
        if not path.is_file():
            raise ValueError(f"--config {path}: no such file")
        data = read_json_object(path, "--config file")
    data.update(flag_values(args, _FLAGS))
    if args.init is not None and not (Path(args.init) / "model.safetensors").is_file():
        raise ValueError(f"--init {args.init}: not a pretrain-geometry checkpoint (no model.safetensors)")
    if args.object_weight is not None:
        data["loss"] = {**data.get("loss", {}), "object": args.object_weight}
    if args.no_png:
        data["png_samples"] = 0
    return GeometryPretrainConfig.from_dict(data, base=GeometryPretrainConfig.tiny())


def _lift_only(args) -> int:
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    from mix3d_core.pretrain.geometry import fit_lift_for_checkpoint

    try:
        m = fit_lift_for_checkpoint(args.out, progress=not args.quiet, environment=args.env)
    except (FileNotFoundError, ValueError) as exc:
        print(f"{_PROG}: {exc}", file=sys.stderr)
        return 2
    xy = m["xy_err_cm"]
    mean = xy["model"]["mean"]
    print(f"object lift: held-out x/y error {'n/a' if mean is None else f'{mean:.2f}'} cm (train-mean x/y "
          f"{xy['train_mean_xy']['mean'] or float('nan'):.2f} cm) over {m['heldout_objects_in_view']} objects "
          f"in view {m['view']}; written to {args.out}")
    return 0


def run(args) -> int:
    if args.lift_only:
        return _lift_only(args)
    started = start_run(_PROG, args, build_config)
    if started is None:
        return 2
    cfg, out = started
    from mix3d_core.pretrain.geometry import pretrain_geometry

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
