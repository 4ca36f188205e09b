"""Does a policy locate the object it must pick? A probe of the first plan of each episode.

At an episode's reset observation the arm is at home, so the expert's first moves point from the
home pose to the object to pick: getting their direction right needs the images and nothing else.
For each checkpoint this prints, on training seeds and on held-out seeds, the cosine between the
policy's first x/y moves (mean of the first 4 actions of the chunk, zero sampling noise) and the
scripted expert's, and the same for the policy shown a flat grey image (the blind baseline of the
same run: what the state and the instruction alone give). A policy that sees where the object is
scores well above its blind self; one that has only learned the average motion does not.

A second probe asks whether the MLLM's conditioning holds that information at all: a ridge
regression from the last token's hidden state to the world x/y of the object to pick, fitted on
sim scenes of one seed range and scored (mean error, cm) on scenes of another, against always
predicting the fitted mean. Information that is there (low probe error) but not used (low
cosine) puts the bottleneck in the action expert, not in perception.

    python benchmarks/bench_policy_probe.py --seeds 16 checkpoints/mix3d_tiny_gated checkpoints/mix3d_tiny_none
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

FIRST = 4  # actions of the first chunk compared (the expert's approach runs for ~10 steps)


def first_moves(policy, env, task: str, seed: int, expert_cls) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(policy xy, blind policy xy, expert xy): mean x/y move of the first FIRST steps."""
    import torch

    from mix3d_core.processor import policy_inputs

    cfg = policy.config
    obs = env.reset(task, seed)
    expert = expert_cls(env)
    expert.reset()
    # the expert is closed loop: roll it for FIRST steps on a copy-free replay (reset again after)
    exp = []
    o = obs
    for _ in range(FIRST):
        a = expert.act(o)
        exp.append(a[:2])
        o, _, _ = env.step(a)
    obs = env.reset(task, seed)
    batch = policy_inputs(obs.images, obs.joint_positions, env.instruction, cfg.camera_names, cfg.image_size)
    noise = torch.zeros(1, cfg.expert.horizon, cfg.expert.action_dim)
    with torch.inference_mode():
        a = policy.sample_actions(batch, noise=noise)[0, :FIRST, :2].mean(0).numpy()      # [2]
        blind = dict(batch, images=torch.full_like(batch["images"], 0.5))
        b = policy.sample_actions(blind, noise=noise)[0, :FIRST, :2].mean(0).numpy()       # [2]
    return a, b, np.mean(exp, axis=0)


def cosine(u: np.ndarray, v: np.ndarray) -> float:
    return float(u @ v / (np.linalg.norm(u) * np.linalg.norm(v) + 1e-12))


def perception_scenes(fit: int, test: int) -> tuple[dict, dict]:
    from mix3d_core.pretrain.grounding import GroundingPretrainConfig, render_scenes

    cfg = GroundingPretrainConfig()
    # seed ranges used by neither the demos, the evaluation plan nor `mix3d pretrain-mllm`
    return (render_scenes(cfg, fit, 4_000_000, progress=False), render_scenes(cfg, test, 4_500_000, progress=False))


def last_token_features(mllm, scenes: dict, batch: int = 32) -> np.ndarray:
    import torch

    from mix3d_core.pretrain.grounding import last_token_state, scene_batch
    from sim_bridge.tasks import TASKS

    instr = [TASKS[t].instruction for t in sorted(TASKS)]
    feats = []
    with torch.inference_mode():
        for i in range(0, len(scenes["labels"]), batch):
            imgs, texts = scene_batch(scenes, np.arange(i, min(i + batch, len(scenes["labels"]))), instr)
            feats.append(last_token_state(mllm.encode(imgs, texts)).float().numpy())    # [b, D]
    return np.concatenate(feats)


def ridge_probe_cm(policy, fit: dict, test: dict, lam: float = 1e-2) -> dict:
    """Source-object x/y from the last-token state: held-out error (cm) vs the mean baseline."""
    xf, xt = last_token_features(policy.mllm, fit), last_token_features(policy.mllm, test)
    mu, sd = xf.mean(0), xf.std(0) + 1e-6
    A = np.c_[(xf - mu) / sd, np.ones(len(xf))]
    B = np.c_[(xt - mu) / sd, np.ones(len(xt))]
    yf, yt = fit["labels"][:, :2], test["labels"][:, :2]
    W = np.linalg.solve(A.T @ A + lam * len(A) * np.eye(A.shape[1]), A.T @ yf)
    return {"probe_cm": round(float(100 * np.linalg.norm(B @ W - yt, axis=1).mean()), 2),
            "mean_baseline_cm": round(float(100 * np.linalg.norm(yf.mean(0) - yt, axis=1).mean()), 2)}


def probe(ckpt: str, seeds: int, seed_base: int, scenes: tuple[dict, dict] | None) -> dict:
    import torch

    from mix3d_core.eval.evaluate import episode_seeds
    from mix3d_core.policy import VLAPolicy
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv
    from sim_bridge.expert import ScriptedExpert
    from sim_bridge.tasks import TASKS

    torch.set_num_threads(1)
    policy = VLAPolicy.from_pretrained(ckpt).eval()
    env = SimEnv(SimConfig(render_depth=False))
    out: dict = {}
    for split, base in (("train_seeds", 0), ("held_out_seeds", seed_base)):
        cos, cos_blind = [], []
        for ti, task in enumerate(TASKS):
            task_seeds = range(seeds) if split == "train_seeds" else episode_seeds(ti, seeds, base)
            for seed in task_seeds:
                a, b, e = first_moves(policy, env, task, seed, ScriptedExpert)
                cos.append(cosine(a, e))
                cos_blind.append(cosine(b, e))
        out[split] = {"cos_policy": round(float(np.mean(cos)), 3), "cos_blind": round(float(np.mean(cos_blind)), 3),
                      "frac_cos_over_0.7": round(float(np.mean(np.asarray(cos) > 0.7)), 3), "n": len(cos)}
    env.close()
    if scenes is not None:
        out["perception_source_xy"] = ridge_probe_cm(policy, *scenes)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+")
    p.add_argument("--seeds", type=int, default=16, help="seeds per task and split")
    p.add_argument("--seed-base", type=int, default=1_000_000, help="held-out seed base (as mix3d eval)")
    p.add_argument("--perception-scenes", type=int, nargs=2, default=(800, 200), metavar=("FIT", "TEST"),
                   help="scenes for the ridge probe of the MLLM state (0 0 = skip)")
    args = p.parse_args()
    t0 = time.perf_counter()
    fit, test = args.perception_scenes
    scenes = perception_scenes(fit, test) if fit > 0 and test > 0 else None
    result = {"probe": "first-plan x/y direction vs the scripted expert (cosine; blind = grey images)",
              "first_actions": FIRST,
              "checkpoints": {c: probe(c, args.seeds, args.seed_base, scenes) for c in args.checkpoints}}
    result["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
