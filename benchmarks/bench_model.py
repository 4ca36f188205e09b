"""Tiny-policy latency per stage on CPU, conditioning reuse, and parameter counts (tiny + full).

Prints one JSON object. Baselines are measured in the same run: fusion cost is a ratio of the
full `sample_actions`; conditioning reuse compares `sample_actions` (4 steps) with one
`encode` + 4 separate DiT steps (ratio ~1 means nothing is recomputed per step).
Run: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_model.py [--threads 1] [--repeats 20]
"""
from __future__ import annotations

import json

import torch
from cpu_timing import median_ms, parse_cpu_args, tiny_obs

from mix3d_core.fusion import build_fusion
from mix3d_core.models.action_expert import ActionExpert
from mix3d_core.models.utils import count_parameters
from mix3d_core.policy import PolicyConfig, VLAPolicy
from mix3d_core.policy.backbones import GeometryEncoder

QWEN_VOCAB = 151936  # Qwen3-VL tokenizer size (the tiny offline tokenizer is smaller)


class _SpecialIds(dict):
    """Ids of chat special tokens for a meta-device build: any distinct ids at the vocab's end."""

    def __missing__(self, key: str) -> int:
        self[key] = QWEN_VOCAB - 1 - len(self)
        return self[key]


def tiny_latency(repeats: int) -> dict:
    torch.manual_seed(0)
    policy = VLAPolicy(PolicyConfig.tiny(fusion="gated")).eval()
    obs = tiny_obs(policy.config)
    c = policy.config.expert
    noise = torch.randn(1, c.horizon, c.action_dim)
    with torch.no_grad():
        geo = policy.geometry(obs["images"])
        out = policy.mllm.encode(obs["images"], obs["instruction"], num_layers=policy.config.cond_layers)
        cond = policy.fusion.fuse(out, geo)
        s = policy.state_norm.normalize(obs["state"])
        tau = torch.zeros(1)
        ms = {
            "vggt_ms": median_ms(lambda: policy.geometry(obs["images"]), repeats),
            "mllm_ms": median_ms(lambda: policy.mllm.encode(obs["images"], obs["instruction"]), repeats),
            "fusion_ms": median_ms(lambda: policy.fusion.fuse(out, geo), repeats),
            "dit_step_ms": median_ms(lambda: policy.expert(noise, tau, s, cond), repeats),
            "encode_ms": median_ms(lambda: policy.encode(obs), repeats),
            "sample_actions_4_steps_ms": median_ms(lambda: policy.sample_actions(obs, noise=noise, num_steps=4), repeats),
        }
    full = ms["sample_actions_4_steps_ms"]
    ms["fusion_over_sample_actions"] = ms["fusion_ms"] / full
    ms["encode_plus_4_dit_steps_ms"] = ms["encode_ms"] + 4 * ms["dit_step_ms"]
    ms["reuse_ratio_sample_over_encode_plus_4_steps"] = full / ms["encode_plus_4_dit_steps_ms"]
    ms["if_recomputed_each_step_ms"] = 4 * (ms["encode_ms"] + ms["dit_step_ms"])
    ms["reuse_speedup_vs_recompute"] = ms["if_recomputed_each_step_ms"] / full
    return ms


def parts(vggt, mllm, fusion, expert) -> dict:
    counts = {"vggt": count_parameters(vggt), "mllm": count_parameters(mllm),
              "fusion": count_parameters(fusion), "expert": count_parameters(expert)}
    counts["total"] = sum(counts.values())
    counts["fusion_over_total"] = counts["fusion"] / counts["total"]
    return counts


def tiny_params() -> dict:
    p = VLAPolicy(PolicyConfig.tiny(fusion="gated"))
    return parts(p.vggt, p.mllm, p.fusion, p.expert)


def full_params(style: str) -> dict:
    """The full preset built on the meta device (no memory, no weights)."""
    from transformers import Qwen3VLForConditionalGeneration

    cfg = PolicyConfig.full(fusion="gated", style=style)
    mcfg = cfg.mllm
    hf = mcfg.hf_config(QWEN_VOCAB, _SpecialIds())
    with torch.device("meta"):
        mllm = Qwen3VLForConditionalGeneration(hf).model  # the encoder uses no LM head
        vggt = GeometryEncoder(cfg.vggt)
        n_tok = cfg.num_views * vggt.tokens_per_view(cfg.image_size)
        fusion = build_fusion(cfg.fusion, cfg.fusion_config(mcfg.hidden_size, vggt.out_dim, n_tok))
        expert = ActionExpert(cfg.expert)
    return parts(vggt, mllm, fusion, expert) | {"dit_layers": cfg.expert.num_layers,
                                                 "cond_layers": cfg.cond_layers}


def main() -> None:
    args = parse_cpu_args(__doc__, repeats=20)
    result = {
        "device": "cpu", "threads": args.threads, "repeats": args.repeats,
        "tiny_latency": tiny_latency(args.repeats),
        "params_tiny": tiny_params(),
        "params_full_groot": full_params("groot"),
        "params_full_pi": full_params("pi"),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
