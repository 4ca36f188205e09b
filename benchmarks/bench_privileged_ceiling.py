"""Where the tiny policy's budget runs out: the same DiT action expert, trained on the same demos
with the same flow matching and normalisation, but conditioned on privileged scene facts (the true
initial pose of the source and the target, and the task id) instead of MLLM/VGGT tokens.

Its closed-loop success on the held-out seeds bounds what the shipped policy could reach with
perfect perception at the same number of training samples. `--noise-cm` adds a per-episode
Gaussian error of that size to the x/y the expert is given (training and evaluation alike), which
stands in for a perception module that localises objects that well. Baseline in the same run: the
scripted expert on the same seeds.

    python benchmarks/bench_privileged_ceiling.py --data runs/demos_all --steps 7000 --batch 16 \
        --episodes 50 --noise-cm 0 --out runs/bench_priv/clean.json

Not a product feature: the sim is read for object poses, which a real robot does not have.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn
from tqdm import tqdm

from mix3d_core.data.dataset import BagDataset, DatasetConfig
from mix3d_core.eval.adapters import ExpertChunkPolicy
from mix3d_core.eval.chunking import ExecutionConfig
from mix3d_core.eval.rollout import run_episode
from mix3d_core.eval.stats import wilson_interval
from mix3d_core.fusion.base import Conditioning
from mix3d_core.models.action_expert import ActionExpert, ActionExpertConfig
from mix3d_core.processor.normalization import Normalizer
from mix3d_core.train.optim import build_scheduler
from mix3d_core.train.run import data_provenance
from sim_bridge.config import SimConfig
from sim_bridge.env import SimEnv
from sim_bridge.tasks import TASKS, object_yaw

NUM_TOKENS = 4  # privileged facts -> this many conditioning tokens (the policy gives the expert ~70)
XY = [0, 1, 7, 8]  # source x, y, target x, y in the feature vector


def scene_features(env: SimEnv) -> np.ndarray:
    """[18]: per task object (source, target) xyz and yaw as sin/cos of yaw and 2*yaw (grasps are
    symmetric under a half turn), then the task one-hot."""
    f: list[float] = []
    for name in (env.task.source, env.task.target):
        yaw = object_yaw(env.data, env.index, name)
        f += [*env.object_position(name), np.sin(2 * yaw), np.cos(2 * yaw), np.sin(yaw), np.cos(yaw)]
    onehot = [float(t == env.task.task_id) for t in sorted(TASKS)]
    return np.asarray(f + onehot, np.float32)


def load_samples(data: list[str], horizon: int) -> dict[str, Tensor]:
    """Every step of every demo: state, the action window a[t:t+T] with its mask, scene features."""
    seeds = {e["bag"]: e["seed"] for e in data_provenance(data)["episodes"]}
    ds = BagDataset(data, DatasetConfig(chunk_len=horizon))
    env = SimEnv(SimConfig(render=False))
    S, A, M, F = [], [], [], []
    for e, ep in enumerate(tqdm(ds.episodes, desc="scene layouts", unit="episode")):
        env.reset(ep.task, seeds[ep.bag.name])
        f = scene_features(env)
        for t in range(len(ep)):
            a, m = ds.action_window(e, t)
            S.append(ep.state[t]); A.append(a); M.append(m); F.append(f)
    env.close()
    return {k: torch.from_numpy(np.stack(v)) for k, v in zip("SAMF", (S, A, M, F))}


class PrivilegedExpert(nn.Module):
    def __init__(self, data: dict[str, Tensor], cfg: ActionExpertConfig) -> None:
        super().__init__()
        self.expert = ActionExpert(cfg)
        d = cfg.cond_dim
        self.embed = nn.Sequential(nn.Linear(data["F"].shape[1], d), nn.SiLU(), nn.Linear(d, d * NUM_TOKENS))
        # the policy's own normalisers (z-score; padded action steps left out)
        self.state_norm = Normalizer(cfg.state_dim).fit(data["S"])
        self.action_norm = Normalizer(cfg.action_dim).fit(data["A"], data["M"])
        self.feature_norm = Normalizer(data["F"].shape[1]).fit(data["F"])

    def cond(self, f: Tensor) -> Conditioning:
        tok = self.embed(self.feature_norm.normalize(f)).view(f.shape[0], NUM_TOKENS, -1)  # [B, N, D]
        return Conditioning(tokens=[tok], mask=[torch.ones(tok.shape[:2], dtype=torch.bool)])

    def loss(self, s: Tensor, a: Tensor, m: Tensor, f: Tensor) -> Tensor:
        return self.expert.loss(self.action_norm.normalize(a), self.state_norm.normalize(s), self.cond(f), m)

    @torch.no_grad()
    def sample(self, s: Tensor, f: Tensor, noise: Tensor) -> Tensor:
        a = self.expert.sample(self.state_norm.normalize(s), self.cond(f), noise)  # [B, T, d_a]
        return self.action_norm.unnormalize(a)


class PrivilegedChunkPolicy:
    """ChunkPolicy over the sim: reads the layout at reset (plus the per-episode x/y error)."""

    def __init__(self, model: PrivilegedExpert, env: SimEnv, noise_m: float) -> None:
        self.model, self.env, self.noise_m = model, env, noise_m
        self.horizon = model.expert.cfg.horizon
        self._gen = torch.Generator()

    def reset(self, task: str, instruction: str, seed: int) -> None:
        self._gen.manual_seed(int(seed))
        f = torch.from_numpy(scene_features(self.env))[None]  # [1, F]
        f[:, XY] += self.noise_m * torch.randn((1, len(XY)), generator=self._gen)
        self.f = f

    def plan(self, obs) -> np.ndarray:
        s = torch.as_tensor(obs.joint_positions, dtype=torch.float32)[None]  # [1, d_s]
        cfg = self.model.expert.cfg
        noise = torch.randn((1, cfg.horizon, cfg.action_dim), generator=self._gen)
        return self.model.sample(s, self.f, noise)[0].numpy()  # [T, d_a]


def train(data: dict[str, Tensor], steps: int, batch: int, lr: float, noise_m: float) -> tuple[PrivilegedExpert, list[float]]:
    """AdamW with the tiny preset's expert LR, 20 warm-up steps and a cosine to 0.1x (as `mix3d train`)."""
    torch.manual_seed(0)
    S, A, M, F = data["S"], data["A"], data["M"], data["F"]
    model = PrivilegedExpert(data, ActionExpertConfig.tiny())
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01, betas=(0.9, 0.95))
    sched = build_scheduler(opt, warmup_steps=20, total_steps=steps, min_ratio=0.1)
    gen, losses = torch.Generator().manual_seed(0), []
    for _ in tqdm(range(steps), desc="train privileged expert", unit="step", mininterval=5):
        i = torch.randint(len(S), (batch,), generator=gen)
        f = F[i].clone()
        if noise_m:
            f[:, XY] += noise_m * torch.randn((batch, len(XY)), generator=gen)
        loss = model.loss(S[i], A[i], M[i], f)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        losses.append(loss.item())
    return model.eval(), losses


def evaluate(make_policy, tasks: list[str], episodes: int, seed_base: int) -> dict:
    env = SimEnv(SimConfig(render=False))
    policy = make_policy(env)
    out = {}
    for task in tasks:
        k = sum(run_episode(env, policy, task, seed_base + j, ExecutionConfig()).success for j in range(episodes))
        lo, hi = wilson_interval(k, episodes)
        out[task] = {"successes": int(k), "episodes": episodes, "rate": k / episodes, "ci95": [lo, hi]}
    env.close()
    k = sum(t["successes"] for t in out.values())
    return {"tasks": out, "mean": k / (episodes * len(tasks))}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", nargs="+", default=["runs/demos_all"], help="demo bag folders")
    p.add_argument("--steps", type=int, default=7000)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--lr", type=float, default=1e-3, help="the tiny preset's lr_expert")
    p.add_argument("--noise-cm", type=float, default=0.0, help="per-episode x/y error of the given poses")
    p.add_argument("--episodes", type=int, default=50, help="held-out seeds per task")
    p.add_argument("--seed-base", type=int, default=1_000_000)
    p.add_argument("--out", type=Path, default=None, help="also write the JSON here")
    args = p.parse_args()
    torch.set_num_threads(1)
    tasks = sorted(TASKS)
    t0 = time.perf_counter()
    data = load_samples(args.data, ActionExpertConfig.tiny().horizon)
    t1 = time.perf_counter()
    model, losses = train(data, args.steps, args.batch, args.lr, args.noise_cm / 100)
    t2 = time.perf_counter()
    priv = evaluate(lambda env: PrivilegedChunkPolicy(model, env, args.noise_cm / 100), tasks,
                    args.episodes, args.seed_base)
    t3 = time.perf_counter()
    expert = evaluate(ExpertChunkPolicy, tasks, args.episodes, args.seed_base)
    result = {
        "benchmark": "privileged_ceiling", "data": args.data, "samples": int(len(data["S"])),
        "steps": args.steps, "batch": args.batch, "lr": args.lr, "noise_cm": args.noise_cm,
        "seed_base": args.seed_base, "final_train_loss": float(np.mean(losses[-500:])),
        "privileged_expert": priv, "scripted_expert": expert,
        "ratio_to_scripted_expert": priv["mean"] / max(expert["mean"], 1e-9),
        "wall_s": {"load": t1 - t0, "train": t2 - t1, "eval": t3 - t2, "expert_eval": time.perf_counter() - t3},
    }
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
