"""SimEnv: every task survives random actions, seeds are deterministic, observations follow the contract."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from sim_bridge.config import SimConfig
from sim_bridge.env import SimEnv
from sim_bridge.tasks import TASKS
from sim_bridge.types import JOINT_NAMES, Observation, RobotInterface, StepResult


@pytest.mark.parametrize("task", sorted(TASKS))
def test_random_actions_stay_physical(physics_env, task):
    env = physics_env
    obs = env.reset(task, seed=7)
    assert env.instruction == TASKS[task].instruction
    assert TASKS[task].source in env.active_objects and TASKS[task].target in env.active_objects
    assert len(env.active_objects) > 2, "scenes carry distractors"
    rng = np.random.default_rng(0)
    cfg = env.cfg
    for _ in range(100):
        action = np.concatenate([rng.uniform(-cfg.max_delta_pos, cfg.max_delta_pos, 3),
                                 rng.uniform(-cfg.max_delta_rot, cfg.max_delta_rot, 3), rng.uniform(0, 1, 1)])
        obs, success, done = env.step(action)
        assert np.all(np.isfinite(env.data.qpos)) and np.all(np.isfinite(env.data.qvel))
        assert env.table_objects_ok(), "an object fell through the table"
        assert not env.warnings(), f"MuJoCo warnings: {env.warnings()}"
        lo, hi = env.index.arm_range[:, 0], env.index.arm_range[:, 1]
        assert np.all(obs.joint_positions[:6] >= lo - 0.05) and np.all(obs.joint_positions[:6] <= hi + 0.05)
    assert obs.step == 100 or done


def test_same_seed_same_first_observation():
    cfg = SimConfig.preset("tiny")
    a, b = SimEnv(cfg), SimEnv(cfg)
    try:
        oa, ob = a.reset("stack_blocks", 3), b.reset("stack_blocks", 3)
        for name in cfg.cameras:
            np.testing.assert_array_equal(oa.images[name], ob.images[name])
        np.testing.assert_array_equal(oa.joint_positions, ob.joint_positions)
        np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
        # a second reset of the same env with the same seed reproduces it too, after other episodes
        a.step(np.array([0.03, 0.0, -0.02, 0.0, 0.0, 0.1, 0.0]))
        a.reset("carrot_on_plate", 9)
        oa2 = a.reset("stack_blocks", 3)
        np.testing.assert_array_equal(oa2.images["primary"], ob.images["primary"])
        other = b.reset("stack_blocks", 4)
        assert not np.array_equal(other.images["primary"], ob.images["primary"]), "seed must change the scene"
    finally:
        a.close()
        b.close()


def test_observation_contract(tiny_env):
    obs = tiny_env.reset("eggplant_in_basket", 0)
    assert isinstance(obs, Observation) and isinstance(tiny_env, RobotInterface)
    assert obs.joint_names == list(JOINT_NAMES)
    assert obs.joint_positions.shape == (8,) and obs.joint_positions.dtype == np.float64
    assert obs.joint_velocities.shape == (8,) and obs.ee_pose.shape == (7,)
    assert abs(np.linalg.norm(obs.ee_pose[3:]) - 1) < 1e-9
    assert obs.step == 0 and obs.time == 0.0
    for name in ("primary", "wrist"):
        img, depth, cam = obs.images[name], obs.depth[name], obs.cameras[name]
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8 and img.std() > 5
        assert depth.shape == (64, 64) and depth.dtype == np.float32 and np.all(depth > 0)
        R = cam.T_world_cam[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert cam.width == cam.height == 64 and cam.K[0, 0] > 0
    result = tiny_env.step(np.zeros(7))
    assert isinstance(result, StepResult) and result.observation.step == 1
    assert result.observation.time == pytest.approx(tiny_env.cfg.control_dt)


def test_depth_and_camera_model_back_project_onto_the_table(tiny_env):
    """Pixels + z-depth + K + T_world_cam (OpenCV) must land on real surfaces: the table top is z = 0."""
    obs = tiny_env.reset("carrot_on_plate", 1)
    cam, depth = obs.cameras["primary"], obs.depth["primary"]
    v, u = np.mgrid[0:cam.height, 0:cam.width]
    rays = np.linalg.inv(cam.K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])  # [3, H*W]
    pts_cam = rays * depth.ravel()[None, :]
    pts = cam.T_world_cam[:3, :3] @ pts_cam + cam.T_world_cam[:3, 3:4]
    on_table = np.abs(pts[2]) < 0.004
    assert on_table.mean() > 0.3, f"only {on_table.mean():.2f} of pixels back-project onto the table"
    # and a known point projects where it is seen: the target object's centre is in front of the camera
    p = tiny_env.object_position("plate")
    pc = np.linalg.inv(cam.T_world_cam) @ np.append(p, 1.0)
    uvw = cam.K @ pc[:3]
    u0, v0 = uvw[:2] / uvw[2]
    assert 0 <= u0 < cam.width and 0 <= v0 < cam.height
    assert abs(depth[int(round(v0)), int(round(u0))] - pc[2]) < 0.02


def test_bad_inputs_name_the_problem(physics_env):
    with pytest.raises(ValueError, match="unknown task"):
        physics_env.reset("fold_the_laundry", 0)
    physics_env.reset("stack_blocks", 0)
    with pytest.raises(ValueError, match="action"):
        physics_env.step(np.zeros(6))
    with pytest.raises(ValueError, match="action"):
        physics_env.step(np.array([np.nan] * 7))
    with pytest.raises(ValueError, match="control_mode"):
        SimConfig(control_mode="torque")
    with pytest.raises(FileNotFoundError, match="robot_xml"):
        SimConfig(robot_xml="/nonexistent/robot.xml")
    with pytest.raises(ValueError, match="preset"):
        SimConfig.preset("huge")


def test_env_import_is_light():
    code = ("import sys, sim_bridge.env, sim_bridge.expert; "
            "bad = [m for m in ('rclpy', 'torch') if m in sys.modules]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
