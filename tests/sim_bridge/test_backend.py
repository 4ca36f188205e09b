"""sim_bridge as the "mujoco" environment of mix3d_core.envs (found through its entry point)."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from mix3d_core.envs import Environment, EnvironmentBackend, SceneEnvironment, load_environment  # noqa: E402
from sim_bridge.backend import MujocoBackend  # noqa: E402
from sim_bridge.cameras import OBJECT_LABELS  # noqa: E402
from sim_bridge.tasks import TASKS  # noqa: E402


def test_the_entry_point_finds_the_sim_and_its_tasks():
    backend = load_environment("mujoco")
    assert isinstance(backend, MujocoBackend) and isinstance(backend, EnvironmentBackend)
    assert backend.tasks() == {t: spec.instruction for t, spec in TASKS.items()}
    assert list(backend.tasks()) == list(TASKS)  # the sim's order: task i gets seed block i


def test_make_maps_options_onto_simconfig_and_the_env_meets_the_protocols():
    env = MujocoBackend().make(image_size=32, cameras=["primary"], render_depth=False, max_steps=7,
                               terminate_on_success=False)
    try:
        cfg = env.cfg
        assert (cfg.image_width, cfg.image_height, cfg.cameras, cfg.max_steps) == (32, 32, ("primary",), 7)
        assert not cfg.render_depth and not cfg.terminate_on_success and cfg.render
        assert isinstance(env, Environment) and isinstance(env, SceneEnvironment)
        obs = env.reset("carrot_on_plate", 3)
        assert obs.images["primary"].shape == (32, 32, 3) and env.instruction == TASKS["carrot_on_plate"].instruction
        pos = env.object_positions()
        assert pos.shape == (len(OBJECT_LABELS), 3) and pos.dtype == np.float32
        parked = [i for i, n in enumerate(OBJECT_LABELS) if n not in env.active_objects]
        assert parked and np.isnan(pos[parked]).all() and np.isfinite(np.delete(pos, parked, 0)).all()
        src, tgt = env.task_objects()
        np.testing.assert_array_equal(src, env.object_position("carrot"))
        np.testing.assert_array_equal(tgt, env.object_position("plate"))
        np.testing.assert_allclose(env.motion_limits, [cfg.max_delta_pos] * 3 + [cfg.max_delta_rot] * 3)
        expert = env.scripted_expert()
        expert.reset()
        assert env.step(expert.act(obs)).observation.step == 1
        rig = env.scene_renderer(["primary", "wrist"], 24)
        try:
            images, depth, cameras, seg = rig.render()
        finally:
            rig.close()
        assert images["wrist"].shape == (24, 24, 3) and depth["primary"].shape == (24, 24)
        assert cameras["primary"].K.shape == (3, 3) and seg["primary"].dtype == np.uint8
    finally:
        env.close()


def test_defaults_are_simconfigs():
    env = MujocoBackend().make(render=False)
    try:
        assert (env.cfg.image_width, env.cfg.max_steps, env.cfg.cameras) == (224, 60, ("primary", "wrist"))
    finally:
        env.close()
