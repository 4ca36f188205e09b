"""Per fusion scheme on the tiny policy (CPU): trainable fusion params and sample_actions latency,
each as a ratio to the `none` base VLA measured in the same run. Prints one JSON object.
Run: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_fusion_schemes.py [--repeats 10]
"""
from __future__ import annotations

import json

import torch
from cpu_timing import median_ms, parse_cpu_args, tiny_obs

from mix3d_core.fusion import list_fusions
from mix3d_core.models.utils import count_parameters
from mix3d_core.policy import PolicyConfig, VLAPolicy


def main() -> None:
    args = parse_cpu_args(__doc__, repeats=10)
    obs = tiny_obs(PolicyConfig.tiny())
    rows = {}
    for name in ["none"] + [n for n in list_fusions() if n != "none"]:
        torch.manual_seed(0)
        policy = VLAPolicy(PolicyConfig.tiny(fusion=name)).eval()
        c = policy.config.expert
        noise = torch.randn(1, c.horizon, c.action_dim)
        rows[name] = {
            "fusion_trainable_params": count_parameters(policy.fusion, trainable_only=True),
            "policy_trainable_params": count_parameters(policy, trainable_only=True),
            "sample_actions_ms": median_ms(lambda: policy.sample_actions(obs, noise=noise), args.repeats),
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
