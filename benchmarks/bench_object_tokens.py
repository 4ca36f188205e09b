"""What the object tokens cost per action chunk on CPU: the tiny gated policy with and without them.

Both policies share every weight they have in common (same seed); the only difference is
`geo_objects` (8 semantic object tokens in the DiT's own context, the tiny preset, against 0, the
ablation, which also drops the second cross-attention). Measured in the same run:
- `chunk_ms`: a whole `sample_actions` from images (VGGT, MLLM, fusion, 4 DiT steps);
- `geometry_ms`: the geometry stage (VGGT; the same in both);
- `condition_ms`: the encoder stage of the split graph (`encode` from precomputed VGGT tokens:
  MLLM, fusion and the object tokens);
- `expert_ms`: the expert stage (4 DiT steps from a ready conditioning).
Calls alternate between the two policies; ratios with / without are the figures, absolute
times depend on the machine.

    OMP_NUM_THREADS=1 python benchmarks/bench_object_tokens.py --threads 1 --repeats 20
"""
from __future__ import annotations

import json
import statistics

import torch
from cpu_timing import call_ms, parse_cpu_args, tiny_obs

from mix3d_core.policy import PolicyConfig, VLAPolicy


def _calls(policy, obs, noise) -> dict:
    """The timed calls of one policy: whole chunk, geometry, encoder stage, expert stage."""
    with torch.no_grad():
        geo = policy.geometry(obs["images"])
        cond = policy.encode(obs, geo=geo)
        state = policy.state_norm.normalize(obs["state"])
    return {"chunk_ms": lambda: policy.sample_actions(obs, noise=noise),
            "geometry_ms": lambda: policy.geometry(obs["images"]),
            "condition_ms": lambda: policy.encode(obs, geo=geo),
            "expert_ms": lambda: policy.expert.sample(state, cond, noise)}


def main() -> int:
    args = parse_cpu_args(__doc__.splitlines()[0], repeats=20)
    runs, calls = {}, {}
    for name, n in (("with_object_tokens", 8), ("without", 0)):
        torch.manual_seed(0)
        policy = VLAPolicy(PolicyConfig.tiny(fusion="gated", geo_objects=n)).eval()
        obs = tiny_obs(policy.config)
        c = policy.config.expert
        noise = torch.randn(1, c.horizon, c.action_dim, generator=torch.Generator().manual_seed(0))
        calls[name] = _calls(policy, obs, noise)
        runs[name] = {"extra_cross_attn": c.extra_cross_attn, "object_tokens": policy.geo_objects is not None,
                      "semantic": policy.geo_objects is not None and policy.config.geo_objects_semantic}
    # interleaved, one call of each policy in turn, so drift in the machine's load hits both alike
    with torch.no_grad():
        for key in calls["without"]:
            times = {name: [] for name in calls}
            for fn in (calls[name][key] for name in calls):
                fn()  # warm-up
            for _ in range(args.repeats):
                for name in calls:
                    times[name].append(call_ms(calls[name][key]))
            for name in calls:
                runs[name][key] = round(statistics.median(times[name]), 2)
    ratio = {k: round(runs["with_object_tokens"][k] / runs["without"][k], 3) for k in calls["without"]}
    print(json.dumps({"benchmark": "object_tokens", "baseline": "the same tiny gated policy with geo_objects=0",
                      "ratio_with_to_without": ratio, "runs": runs, "threads": args.threads,
                      "repeats": args.repeats,
                      "command": f"python benchmarks/bench_object_tokens.py --threads {args.threads} "
                                 f"--repeats {args.repeats}"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
