"""The committed 3D-Mix checkpoint: small safetensors with its provenance, and in closed loop,
in-process, it succeeds at least once per task on a fixed list of held-out seeds.

The seeds were fixed before the checkpoint was trained (SUCCESS_SEEDS below: the first four
seeds of each task in the evaluation plan, `mix3d eval` defaults); the test asserts success
itself. Full success rates: README / benchmarks/bench_eval.py."""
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
# fixed before training: the first 4 held-out seeds of each task (task index i -> 1,000,000 + 10,000 i + k)
SUCCESS_SEEDS = {
    "spoon_on_towel": (1_000_000, 1_000_001, 1_000_002, 1_000_003),
    "carrot_on_plate": (1_010_000, 1_010_001, 1_010_002, 1_010_003),
    "stack_blocks": (1_020_000, 1_020_001, 1_020_002, 1_020_003),
    "eggplant_in_basket": (1_030_000, 1_030_001, 1_030_002, 1_030_003),
}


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


def test_succeeds_at_least_once_per_task_on_fixed_held_out_seeds(adapter):
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv
    from sim_bridge.tasks import TASKS

    assert [episode_seeds(i, 4, SEED_BASE) for i in range(4)] == [list(SUCCESS_SEEDS[t]) for t in TASKS]
    env = SimEnv(SimConfig(render_depth=False))
    results = {task: [run_episode(env, adapter, task, seed, ExecutionConfig()).success for seed in seeds]
               for task, seeds in SUCCESS_SEEDS.items()}
    env.close()
    assert all(any(r) for r in results.values()), results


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
