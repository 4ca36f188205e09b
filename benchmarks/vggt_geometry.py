"""Latency of the VGGT geometry-feature path vs the full VGGT forward (baseline), same run.

Prints one JSON object. Default: tiny preset on CPU (seconds); `--preset full` for a GPU machine.
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from mix3d_core.models.utils import count_parameters
from mix3d_core.models.vggt import VGGT, VGGTConfig, geometry_features


def _time_ms(fn, reps: int, device: torch.device) -> float:
    fn()  # warm-up
    times = []
    for _ in range(reps):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--preset", choices=("tiny", "full"), default="tiny")
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--reps", type=int, default=10)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = ap.parse_args()

    device = torch.device(args.device)
    cfg = VGGTConfig.tiny() if args.preset == "tiny" else VGGTConfig.full()
    dtype = torch.bfloat16 if device.type == "cuda" and args.preset == "full" else torch.float32
    torch.manual_seed(0)
    model = VGGT(cfg).to(device=device, dtype=dtype).eval()
    images = torch.rand(1, args.views, 3, cfg.img_size, cfg.img_size, device=device)

    with torch.no_grad():
        full_ms = _time_ms(lambda: model(images), args.reps, device)
        agg_ms = _time_ms(lambda: model.aggregator(images), args.reps, device)
        geo_ms = _time_ms(lambda: geometry_features(model, images), args.reps, device)
        geo = geometry_features(model, images)

    print(json.dumps({
        "preset": args.preset,
        "device": str(device),
        "dtype": str(dtype).removeprefix("torch."),
        "views": args.views,
        "image_size": cfg.img_size,
        "params_total": count_parameters(model),
        "params_aggregator": count_parameters(model.aggregator),
        "geometry_tokens_shape": list(geo.shape),
        "baseline_full_vggt_forward_ms": round(full_ms, 3),
        "aggregator_all_layers_ms": round(agg_ms, 3),
        "geometry_features_ms": round(geo_ms, 3),
        "geometry_vs_full_forward_ratio": round(geo_ms / full_ms, 4),
        "aggregator_vs_full_forward_ratio": round(agg_ms / full_ms, 4),
    }))


if __name__ == "__main__":
    main()
