"""Smoke check of the committed 3D-Mix checkpoint: small safetensors with its provenance, and it
runs closed loop on held-out seeds (success rates: README / benchmarks/bench_eval.py)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from mix3d_core.eval.adapters import VLAPolicyAdapter
from mix3d_core.eval.chunking import ExecutionConfig
from mix3d_core.eval.evaluate import check_held_out, episode_seeds
from mix3d_core.eval.rollout import run_episode

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[3]
CKPT = ROOT / "checkpoints" / "mix3d_tiny_gated"
SEED_BASE = 1_000_000       # the evaluation default (mix3d eval --seed-base)


@pytest.fixture(scope="module")
def adapter():
    from mix3d_core.policy import VLAPolicy

    assert (CKPT / "model.safetensors").is_file(), f"shipped checkpoint missing at {CKPT}"
    # one thread: the rollouts are then bit-reproducible on any machine of this kind
    torch.set_num_threads(1)
    return VLAPolicyAdapter(VLAPolicy.from_pretrained(str(CKPT)))


def test_checkpoint_is_small_safetensors_with_its_provenance():
    size = sum(f.stat().st_size for f in CKPT.rglob("*") if f.is_file())
    assert size <= 25 * 2**20, f"checkpoint is {size / 2**20:.1f} MB"
    assert not list(CKPT.rglob("*.pt")) and not list(CKPT.rglob("*.bin")) and not list(CKPT.rglob("*.pkl"))
    prov = json.loads((CKPT / "training.json").read_text())
    plan = [s for i in range(4) for s in episode_seeds(i, 50, SEED_BASE)]
    check_held_out(plan, prov["data_seeds"])  # evaluation seeds were never trained on


def test_runs_closed_loop_on_held_out_seeds(adapter):
    """One held-out episode per task: the committed weights load, plan chunks of the configured
    shape with finite actions and a valid gripper command, and the episode runs to its end.
    (Success rates of these weights are in README / benchmarks/bench_eval.py.)"""
    import numpy as np
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv
    from sim_bridge.tasks import TASKS

    env = SimEnv(SimConfig(render_depth=False, max_steps=16))
    for task_index, task in enumerate(TASKS):
        seed = episode_seeds(task_index, 1, SEED_BASE)[0]
        obs = env.reset(task, seed)
        adapter.reset(task, env.instruction, seed)
        chunk = adapter.plan(obs)
        assert chunk.shape == (adapter.horizon, 7) and np.isfinite(chunk).all()
        assert (-0.1 <= chunk[:, 6]).all() and (chunk[:, 6] <= 1.1).all()  # gripper 1 open / 0 closed
        r = run_episode(env, adapter, task, seed, ExecutionConfig())
        assert r.steps == 16 or r.success
    env.close()
