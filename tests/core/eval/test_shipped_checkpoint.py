"""Smoke check of the committed 3D-Mix checkpoint: it loads, and in-process on the first held-out
seeds of the evaluation plan it succeeds at least once per task (full numbers: benchmarks/)."""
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
SEEDS_PER_TASK = 8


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


@pytest.mark.parametrize("task_index,task", list(enumerate(
    ["spoon_on_towel", "carrot_on_plate", "stack_blocks", "eggplant_in_basket"])))
def test_succeeds_at_least_once_per_task(adapter, task_index, task):
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv
    from sim_bridge.tasks import TASKS

    assert list(TASKS)[task_index] == task  # the evaluation's task order, hence its seeds
    env = SimEnv(SimConfig(render_depth=False))
    results = []
    for seed in episode_seeds(task_index, SEEDS_PER_TASK, SEED_BASE):
        results.append(run_episode(env, adapter, task, seed, ExecutionConfig()))
        if results[-1].success:
            break
    env.close()
    assert any(r.success for r in results), \
        f"{task}: no success in {len(results)} held-out episodes ({[r.steps for r in results]} steps)"
