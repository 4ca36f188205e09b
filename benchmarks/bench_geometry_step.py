"""Cost of one `pretrain-geometry` step at the tiny preset's 224 px, per variant, in one run.

Variants (each the same loop, `mix3d_core.pretrain.geometry.train_geometry`, with the object head):
fp32 with every head every step (the baseline), bf16 autocast, and `dense_every` K (the
full-resolution depth / point-map DPT heads on every K-th step only). Rounds are interleaved so
load changes hit every variant alike. Prints JSON: seconds per step (median over rounds) and the
ratio to the baseline, with the CPU's bf16/AMX flags (bf16 autocast only pays on CPUs with AMX).

    python benchmarks/bench_geometry_step.py [--steps 6] [--rounds 2] [--dense-every 4] [--out FILE]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time

from report_json import emit

os.environ.setdefault("MUJOCO_GL", "egl")


def cpu_flags() -> dict:
    try:
        flags = next(ln for ln in open("/proc/cpuinfo") if ln.startswith("flags")).split()
    except (OSError, StopIteration):
        flags = []
    return {f: f in flags for f in ("avx512f", "avx512_bf16", "amx_bf16", "amx_tile")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=6, help="steps per variant and round")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--dense-every", type=int, default=4)
    ap.add_argument("--renders", type=int, default=8, help="scenes rendered for the batches")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--note", default="")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)

    import torch

    from mix3d_core.models.vggt import VGGT
    from mix3d_core.pretrain.geometry import GeometryPretrainConfig, train_geometry
    from mix3d_core.pretrain.geometry_data import load_or_render
    from mix3d_core.pretrain.object_targets import ObjectHead

    torch.set_num_threads(args.threads)
    base = GeometryPretrainConfig.tiny(renders=args.renders, heldout=1, steps=args.steps, log_every=args.steps,
                                       png_samples=0)
    with tempfile.TemporaryDirectory() as tmp:
        train = load_or_render(base.render_spec("train"), tmp, "train", False)
    variants = {"fp32": {}, "bf16": {"precision": "bf16"},
                f"fp32_dense_every_{args.dense_every}": {"dense_every": args.dense_every}}
    times: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(args.rounds):
        for name, kw in variants.items():
            cfg = dataclasses.replace(base, **kw)
            torch.manual_seed(0)
            model = VGGT(cfg.vggt_config)
            head = ObjectHead(cfg.vggt_config.feature_dim, len(train["object_names"]))
            t0 = time.perf_counter()
            train_geometry(model, train, cfg, progress=False, head=head)
            times[name].append((time.perf_counter() - t0) / args.steps)
    per_step = {k: round(statistics.median(v), 3) for k, v in times.items()}
    report = {"benchmark": "geometry_step", "command": " ".join(["python", *sys.argv]), "note": args.note,
              "img_size": base.vggt.img_size, "batch_size": base.batch_size, "views": len(base.cameras),
              "threads": args.threads, "cpu_flags": cpu_flags(), "load_avg_1m": os.getloadavg()[0],
              "steps_per_variant_round": args.steps, "rounds": args.rounds,
              "seconds_per_step": per_step, "seconds_per_step_rounds": times,
              "ratio_vs_fp32": {k: round(v / per_step["fp32"], 3) for k, v in per_step.items()}}
    emit(report, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
