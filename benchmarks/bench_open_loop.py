"""Does a trained policy's action depend on the scene? Open-loop imitation on recorded demo frames.

For episodes of the policy's own training split and of its held-out validation split (the same
`split(val_fraction, seed)` as `mix3d train`), the policy plans a chunk from a recorded
observation (frozen features read from the feature cache, as in training) and the chunk is
compared with the demonstration's next actions:

- `first_step_cm`: at the episode's first frame, the distance between the first planned and the
  demonstrated gripper translation (cm per control step). The first frame is where the scene
  alone decides where to go: the arm has not moved yet and every episode starts the same way.
- `chunk_cm`: the same, averaged over the chunk, at frames 0 and `--mid-frame`.

Baseline in the same run: the mean demonstrated action (per chunk step) of the evaluated
training episodes, which knows the task distribution but not the scene. A policy whose
`first_step_cm` is not below that baseline's plans as if it did not see where the objects are.

    python benchmarks/bench_open_loop.py --ckpt runs/v5_none --ckpt runs/v6_gated --episodes 40 \
        --out runs/open_loop.json
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_json import emit  # noqa: E402


def split_bags(data: str, val_fraction: float, seed: int) -> tuple[list[Path], list[Path]]:
    """(train, val) bag paths as `BagDataset.split` splits `find_bags(data)` (the same rule,
    `split_indices`; the same episodes while every bag is readable, as in a collected set)."""
    from mix3d_core.data.dataset import find_bags, split_indices

    bags = find_bags(data)
    train, val = split_indices(len(bags), val_fraction, seed)
    return [bags[i] for i in train], [bags[i] for i in val]


def chunk_errors(policy, bags: list[Path], mid_frame: int, seed: int) -> dict:
    """Planned vs demonstrated chunks at frames 0 and `mid_frame` of each bag (cached features)."""
    from mix3d_core.data import feature_cache_data as fcd
    from mix3d_core.data.dataset import BagDataset
    from mix3d_core.data.dataset import collate as plain_collate
    from mix3d_core.data.feature_cache_build import dataset_config

    ds = BagDataset(bags, dataset_config(policy))
    kinds = fcd.training_kinds(policy, freeze_mllm=True)
    data = fcd.CachedFeatureDataset(ds, fcd.shard_paths(policy, ds.episodes, kinds)) if kinds else ds
    collate = fcd.collate_cached if kinds else plain_collate
    cfg = policy.config.expert
    planned, demo, first = [], [], []
    start = 0
    for e, ep in enumerate(ds.episodes):
        for t in sorted({0, min(mid_frame, len(ep.actions) - 1)}):
            batch = collate([data[start + t]])
            gen = torch.Generator().manual_seed(seed + 1000 * e + t)
            noise = torch.randn(1, cfg.horizon, cfg.action_dim, generator=gen)
            with torch.inference_mode():
                a = policy.sample_actions(batch, noise=noise)[0].float().numpy()  # [T, d_a]
            planned.append(a[:, :3])
            demo.append(batch["actions"][0, :, :3].numpy())
            first.append(t == 0)
        start += len(ep.actions)
    return {"planned": np.stack(planned), "demo": np.stack(demo), "first": np.array(first)}


def score(r: dict, mean_first: np.ndarray, mean_all: np.ndarray) -> dict:
    """Errors in cm per control step; baselines: the mean first chunk (first step) and the mean
    chunk over both frames (whole chunk), both [T, 3] from the evaluated training episodes."""
    p, d, f = r["planned"], r["demo"], r["first"]
    err = np.linalg.norm(p - d, axis=-1)  # [N, T] metres per step
    cm = lambda x: round(float(100 * x), 3)  # noqa: E731
    return {"first_step_cm": cm(err[f, 0].mean()),
            "first_step_mean_action_cm": cm(np.linalg.norm(mean_first[0] - d[f, 0], axis=-1).mean()),
            "chunk_cm": cm(err.mean()), "chunk_mean_action_cm": cm(np.linalg.norm(mean_all[None] - d, axis=-1).mean()),
            "demo_first_step_cm": cm(np.linalg.norm(d[f, 0], axis=-1).mean()), "frames": int(len(p)),
            "episodes": int(f.sum())}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", action="append", required=True, help="policy checkpoint (repeatable)")
    ap.add_argument("--data", default=None, help="demo bags (default: the checkpoint's training data)")
    ap.add_argument("--episodes", type=int, default=40, help="episodes per split")
    ap.add_argument("--mid-frame", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0, help="episode choice and sampling noise")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--note", default="")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    import yaml

    from mix3d_core.policy import load_policy

    results, t0 = {}, time.perf_counter()
    for ckpt in args.ckpt:
        tc = yaml.safe_load((Path(ckpt) / "train_config.yaml").read_text())
        data = args.data or tc["data"][0]
        train_bags, val_bags = split_bags(data, float(tc.get("val_fraction", 0.1)), int(tc.get("seed", 0)))
        rng = np.random.default_rng(args.seed)
        pick = lambda bags: [bags[i] for i in sorted(rng.choice(len(bags), min(args.episodes, len(bags)),  # noqa: E731
                                                                 replace=False))]
        policy = load_policy(ckpt).eval()
        tr = chunk_errors(policy, pick(train_bags), args.mid_frame, args.seed)
        va = chunk_errors(policy, pick(val_bags), args.mid_frame, args.seed)
        mean_first = tr["demo"][tr["first"]].mean(0)  # [T, 3] at the first frame: the scene-blind plan
        mean_all = tr["demo"].mean(0)  # [T, 3]
        s_tr, s_va = score(tr, mean_first, mean_all), score(va, mean_first, mean_all)
        info = json.loads((Path(ckpt) / "trainer_state.json").read_text()) if (Path(ckpt) / "trainer_state.json").is_file() else {}
        results[ckpt] = {"fusion": policy.config.fusion, "step": info.get("step"), "train_split": s_tr,
                         "val_split": s_va, "data": data}
    out = {"benchmark": "open_loop",
           "question": "does the planned first action follow the demonstration (scene-dependent) or the mean action?",
           "baseline": "first_step_mean_action_cm: the mean first demonstrated action of the evaluated training episodes",
           "episodes_per_split": args.episodes, "mid_frame": args.mid_frame, "results": results,
           "wall_s": round(time.perf_counter() - t0, 1), "note": args.note,
           "command": "python benchmarks/bench_open_loop.py " + shlex.join(argv)}
    emit(out, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
