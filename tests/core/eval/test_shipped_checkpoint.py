"""The committed 3D-Mix checkpoint: small safetensors with its provenance, and a success per task
on held-out seeds chosen before its training ended (success rates over 200 seeds: README /
benchmarks/bench_eval.py)."""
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
# Chosen (and written into docs/tiny-recipe-log.md, "Chosen before these runs finished") before the
# shipped pair's training runs ended: the first three held-out seeds of every task, and the bar
# that at least one of them succeeds per task.
CHOSEN_PER_TASK = 3


@pytest.fixture(scope="module")
def adapter():
    from mix3d_core.policy import VLAPolicy

    assert (CKPT / "model.safetensors").is_file(), f"shipped checkpoint missing at {CKPT}"
    # one thread, as `mix3d eval` in benchmarks/bench_eval.py: the rollouts are then
    # bit-reproducible on any machine of this kind
    torch.set_num_threads(1)
    return VLAPolicyAdapter(VLAPolicy.from_pretrained(str(CKPT)))


def test_checkpoint_is_small_safetensors_with_its_provenance():
    size = sum(f.stat().st_size for f in CKPT.rglob("*") if f.is_file())
    assert size <= 25 * 2**20, f"checkpoint is {size / 2**20:.1f} MB"
    assert not list(CKPT.rglob("*.pt")) and not list(CKPT.rglob("*.bin")) and not list(CKPT.rglob("*.pkl"))
    prov = json.loads((CKPT / "training.json").read_text())
    plan = [s for i in range(4) for s in episode_seeds(i, 50, SEED_BASE)]
    check_held_out(plan, prov["data_seeds"])  # evaluation seeds were never trained on


@pytest.fixture(scope="module")
def env():
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv

    e = SimEnv(SimConfig(render_depth=False))  # as `mix3d eval`: the policy reads RGB only
    yield e
    e.close()


def _task_cases():
    from sim_bridge.tasks import TASKS

    # Every task is expected to pass. The weights shipped before (v9) missed spoon_on_towel's three
    # seeds, and those before them carrot's; a task that a future checkpoint misses is marked here
    # with a strict xfail naming the checkpoint, so the test says so and flips the day it passes.
    missed: set[str] = set()
    miss = pytest.mark.xfail(strict=True, reason="shipped weights: 0/3 successes on the chosen seeds")
    return [pytest.param(i, t, marks=miss if t in missed else ()) for i, t in enumerate(TASKS)]


@pytest.mark.parametrize("task_index,task", _task_cases())
def test_succeeds_on_held_out_seeds_chosen_before_training_ended(adapter, env, task_index, task):
    """At least one of the task's first three held-out seeds ends in success (the sim's own
    success check), closed loop with `mix3d eval`'s default chunk execution (the checkpoint's own
    executed steps per chunk, `expert.execute_steps`). Each episode's first
    plan is checked on the way: the configured chunk shape, finite actions, a valid gripper command."""
    import numpy as np

    outcomes = []
    for seed in episode_seeds(task_index, CHOSEN_PER_TASK, SEED_BASE):
        obs = env.reset(task, seed)
        adapter.reset(task, env.instruction, seed)
        chunk = adapter.plan(obs)
        assert chunk.shape == (adapter.horizon, 7) and np.isfinite(chunk).all()
        assert (-0.1 <= chunk[:, 6]).all() and (chunk[:, 6] <= 1.1).all()  # gripper 1 open / 0 closed
        execution = ExecutionConfig().with_default_steps(adapter.execute_steps)
        outcomes.append(bool(run_episode(env, adapter, task, seed, execution).success))
    assert any(outcomes), f"{task}: no success on seeds {episode_seeds(task_index, CHOSEN_PER_TASK, SEED_BASE)}"
