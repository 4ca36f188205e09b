"""Benchmark of `mix3d pretrain-geometry` (tiny VGGT, 112x112, 2 sim cameras) on this machine.

Prints one JSON object: pretraining throughput (steps/s, images/s), render throughput, and the
held-out depth abs-rel / RMSE of the trained model next to the trivial baselines of the same run
(per-image mean depth, train-set mean depth per camera, train-set mean depth map per camera),
with ratios model / baseline. Runs in about 1-3 minutes on 2 CPU cores.

    python benchmarks/bench_geometry_pretrain.py [--steps 120] [--renders 32] [--threads 2]
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--renders", type=int, default=32)
    ap.add_argument("--heldout", type=int, default=8)
    ap.add_argument("--batch-size", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", help="keep the run here (default: a temporary directory)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)

    import torch

    from mix3d_core.pretrain.geometry import GeometryPretrainConfig, pretrain_geometry

    torch.set_num_threads(args.threads)
    cfg = GeometryPretrainConfig.tiny(renders=args.renders, heldout=args.heldout, steps=args.steps,
                                      batch_size=args.batch_size, log_every=max(args.steps // 10, 1),
                                      png_samples=0)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or tmp
        t0 = time.perf_counter()
        m = pretrain_geometry(cfg, out, progress=False).metrics
        wall = time.perf_counter() - t0
    d = m["heldout"]["depth"]
    run = m["train"]
    views = len(m["renders"]["cameras"])
    result = {
        "benchmark": "geometry_pretrain",
        "device": f"cpu x{torch.get_num_threads()} ({platform.processor() or platform.machine()})",
        "model": {"vggt": "tiny", "img_size": m["renders"]["img_size"], "parameters": m["parameters"], "views": views},
        "steps": run["steps"],
        "batch_size": cfg.batch_size,
        "steps_per_s": run["steps_per_s"],
        "images_per_s": run["steps_per_s"] * cfg.batch_size * views,
        "renders": m["renders"]["train"] + m["renders"]["heldout"],
        "renders_per_s": (m["renders"]["train"] + m["renders"]["heldout"]) / max(m["renders"]["seconds"], 1e-9),
        "heldout_depth_abs_rel": d["model"]["abs_rel"],
        "heldout_depth_rmse_m": d["model"]["rmse_m"],
        "baseline_per_image_mean_abs_rel": d["per_image_mean"]["abs_rel"],
        "baseline_train_mean_abs_rel": d["train_mean"]["abs_rel"],
        "baseline_train_mean_map_abs_rel": d["train_mean_map"]["abs_rel"],
        "ratio_abs_rel_vs_per_image_mean": d["model"]["abs_rel"] / d["per_image_mean"]["abs_rel"],
        "ratio_abs_rel_vs_train_mean": d["model"]["abs_rel"] / d["train_mean"]["abs_rel"],
        "ratio_abs_rel_vs_train_mean_map": d["model"]["abs_rel"] / d["train_mean_map"]["abs_rel"],
        "ratio_rmse_vs_per_image_mean": d["model"]["rmse_m"] / d["per_image_mean"]["rmse_m"],
        "loss_first": run["loss_curve"][0]["total"],
        "loss_last": run["loss_curve"][-1]["total"],
        "wall_s": wall,
        "python": sys.version.split()[0],
        "torch": torch.__version__,
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
