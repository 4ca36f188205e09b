"""The scripted expert solves every task on at least 90% of 20 seeds (render off for speed), and the
grasp-yaw measure the failure-stage benchmark reads agrees with its grasps."""
from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.expert import ScriptedExpert, finger_yaw, grasp_yaw_error, run_expert_episode
from sim_bridge.rotations import top_down
from sim_bridge.tasks import TASKS, object_yaw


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


@pytest.mark.parametrize("task, period", [("eggplant_in_basket", np.pi), ("stack_blocks", np.pi / 2)])
def test_grasp_yaw_error_is_the_offset_from_the_sources_yaw_modulo_its_symmetry(physics_env, task, period):
    """Elongated sources repeat every 180 degrees, the block every 90: an offset of one period reads
    as no error, and a small offset reads as itself whichever side it is on."""
    physics_env.reset(task, 3)
    src_yaw = object_yaw(physics_env.data, physics_env.index, TASKS[task].source)
    for offset in (0.0, 0.2, -0.3, period, period + 0.2, -period - 0.3):
        want = (offset + period / 2) % period - period / 2
        got = grasp_yaw_error(physics_env, top_down(src_yaw + offset))
        assert got == pytest.approx(want, abs=1e-6), (offset, got)
    assert finger_yaw(top_down(0.7)) == pytest.approx(0.7)


def test_the_experts_grasp_attempt_is_aligned_with_the_source(physics_env):
    """The expert closes its fingers at the yaw grasp_yaw_error measures from (under 3 degrees)."""
    obs = physics_env.reset("carrot_on_plate", 2)
    expert = ScriptedExpert(physics_env)
    expert.reset()
    for _ in range(physics_env.cfg.max_steps):
        a = expert.act(obs)
        if a[6] < 0.5:
            break
        obs, _, _ = physics_env.step(a)
    err = grasp_yaw_error(physics_env, physics_env.data.site_xmat[physics_env.index.site].reshape(3, 3))
    assert a[6] < 0.5 and abs(np.degrees(err)) < 3.0
