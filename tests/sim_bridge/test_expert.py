"""The scripted expert solves every task on at least 90% of 20 seeds (render off for speed)."""
from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.expert import ScriptedExpert, run_expert_episode
from sim_bridge.tasks import TASKS


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(TASKS))
def test_expert_success_rate(physics_env, task):
    results = [run_expert_episode(physics_env, task, seed) for seed in range(20)]
    successes = sum(ok for ok, _ in results)
    assert successes >= 18, f"{task}: expert succeeded on {successes}/20 seeds"
    assert all(steps <= physics_env.cfg.max_steps for _, steps in results)


def test_expert_emits_policy_actions(physics_env):
    obs = physics_env.reset("carrot_on_plate", 5)
    expert = ScriptedExpert(physics_env)
    expert.reset()
    cfg = physics_env.cfg
    for _ in range(8):
        a = expert.act(obs)
        assert a.shape == (7,) and np.all(np.abs(a[:3]) <= cfg.max_delta_pos + 1e-9)
        assert np.all(np.abs(a[3:6]) <= cfg.max_delta_rot + 1e-9) and a[6] in (0.0, 1.0)
        obs, _, _ = physics_env.step(a)
    assert expert.phase in ("descend", "grasp", "lift")


def test_success_needs_the_object_placed(physics_env):
    """Doing nothing never succeeds: the check looks at the objects, not at time."""
    physics_env.reset("stack_blocks", 1)
    done, success = False, False
    while not done:
        _, success, done = physics_env.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    assert not success and physics_env.step_count == physics_env.cfg.max_steps
