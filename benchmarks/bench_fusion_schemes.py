"""Per fusion scheme on the tiny policy (CPU): trainable fusion params and sample_actions latency,
each as a ratio to the `none` base VLA measured in the same run. Prints one JSON object.
Run: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_fusion_schemes.py [--repeats 10]
"""
from __future__ import annotations

import argparse
import json
import logging
import statistics
import time

import torch

from mix3d_core.fusion import list_fusions
from mix3d_core.models.utils import count_parameters
from mix3d_core.policy import PolicyConfig, VLAPolicy


def latency_ms(policy: VLAPolicy, obs: dict, noise: torch.Tensor, repeats: int) -> float:
    policy.sample_actions(obs, noise=noise)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        policy.sample_actions(obs, noise=noise)
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1000.0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    logging.basicConfig(level=logging.ERROR)
    obs = {"images": torch.rand(1, 2, 3, 112, 112), "instruction": ["pick up the red cube"],
           "state": torch.randn(1, 8)}
    rows = {}
    for name in ["none"] + [n for n in list_fusions() if n != "none"]:
        torch.manual_seed(0)
        policy = VLAPolicy(PolicyConfig.tiny(fusion=name)).eval()
        c = policy.config.expert
        noise = torch.randn(1, c.horizon, c.action_dim)
        rows[name] = {
            "fusion_trainable_params": count_parameters(policy.fusion, trainable_only=True),
            "policy_trainable_params": count_parameters(policy, trainable_only=True),
            "sample_actions_ms": latency_ms(policy, obs, noise, args.repeats),
            "needs_vggt_at_inference": policy.fusion.needs_vggt_at_inference,
        }
    base = rows["none"]
    for r in rows.values():
        r["trainable_params_ratio_to_none"] = r["policy_trainable_params"] / base["policy_trainable_params"]
        r["latency_ratio_to_none"] = r["sample_actions_ms"] / base["sample_actions_ms"]
    print(json.dumps({"device": "cpu", "threads": args.threads, "repeats": args.repeats,
                      "baseline": "none", "schemes": rows}, indent=2))


if __name__ == "__main__":
    main()
