"""Control: IK tracks small EE deltas, limits hold, joint-position mode, and a robot model swap."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim_bridge.config import SimConfig
from sim_bridge.env import SimEnv
from sim_bridge.rotations import mat_to_rotvec, quat_to_mat, rpy_to_mat

MENAGERIE = Path(__file__).resolve().parents[3] / "shared" / "robots" / "trossen_wx250s" / "wx250s.xml"


def _track(env: SimEnv, n: int = 25, seed: int = 0) -> tuple[float, float]:
    """Mean position error (m) and rotation error (rad) of the site vs. previous pose + delta."""
    rng = np.random.default_rng(seed)
    obs = env.reset("carrot_on_plate", seed)
    pos_err, rot_err = [], []
    for _ in range(n):
        a = np.concatenate([rng.uniform(-0.02, 0.02, 3), rng.uniform(-0.1, 0.1, 3), [1.0]])
        p0, R0 = obs.ee_pose[:3], quat_to_mat(obs.ee_pose[3:])
        obs, _, _ = env.step(a)
        pos_err.append(np.linalg.norm(obs.ee_pose[:3] - (p0 + a[:3])))
        rot_err.append(np.linalg.norm(mat_to_rotvec(quat_to_mat(obs.ee_pose[3:]) @ (rpy_to_mat(a[3:6]) @ R0).T)))
    return float(np.mean(pos_err)), float(np.mean(rot_err))


def test_ik_tracks_small_ee_deltas(physics_env):
    pos_err, rot_err = _track(physics_env)
    assert pos_err < 0.01, f"mean EE position error {pos_err * 100:.2f} cm"
    assert rot_err < 0.1, f"mean EE rotation error {rot_err:.3f} rad"


def test_zero_action_holds_still(physics_env):
    obs = physics_env.reset("stack_blocks", 2)
    start = obs.ee_pose[:3].copy()
    for _ in range(10):
        obs, _, _ = physics_env.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    assert np.linalg.norm(obs.ee_pose[:3] - start) < 0.003


def test_workspace_limits(physics_env):
    env = physics_env
    obs = env.reset("stack_blocks", 0)
    for _ in range(15):
        obs, _, _ = env.step(np.array([0, 0, -0.05, 0, 0, 0, 1.0]))
    p_cmd, _ = env.controller.fk(env.controller.q_cmd)
    assert p_cmd[2] >= env.cfg.workspace_min[2] - 1e-3
    for _ in range(15):
        obs, _, _ = env.step(np.array([0.05, 0, 0.05, 0, 0, 0, 1.0]))
    p_cmd, _ = env.controller.fk(env.controller.q_cmd)
    assert p_cmd[0] <= env.cfg.workspace_max[0] + 1e-3 and p_cmd[2] <= env.cfg.workspace_max[2] + 1e-3
    assert np.all(np.isfinite(env.data.qpos)) and not env.warnings()


def test_joint_position_mode_reaches_and_clamps():
    env = SimEnv(SimConfig(render=False, control_mode="joint_pos"))
    try:
        env.reset("stack_blocks", 0)
        target = np.array([0.3, 0.1, 0.2, 0.0, 1.0, -0.4, 0.0])
        for _ in range(5):
            obs, _, _ = env.step(target)
        np.testing.assert_allclose(obs.joint_positions[:6], target[:6], atol=0.03)
        assert obs.joint_positions[6] < 0.02, "gripper 0 closes the fingers"
        obs, _, _ = env.step(np.array([0.0, 9.0, 0.2, 0.0, 1.0, 0.0, 1.0]))  # shoulder far past its limit
        assert env.controller.q_cmd[1] == pytest.approx(env.index.arm_range[1, 1])
    finally:
        env.close()


def test_gripper_convention_one_is_open(physics_env):
    env = physics_env
    env.reset("stack_blocks", 0)
    obs, _, _ = env.step(np.array([0, 0, 0, 0, 0, 0, 0.0]))
    closed = obs.joint_positions[6] - obs.joint_positions[7]
    obs, _, _ = env.step(np.array([0, 0, 0, 0, 0, 0, 1.0]))
    opened = obs.joint_positions[6] - obs.joint_positions[7]
    assert opened > closed + 0.03


@pytest.mark.skipif(not MENAGERIE.is_file(), reason=f"Menagerie wx250s model not found at {MENAGERIE}")
def test_swap_in_menagerie_wx250s():
    env = SimEnv(SimConfig.preset("tiny", robot_xml=str(MENAGERIE)))
    try:
        assert env.index.gripper_open[0] == pytest.approx(0.037)
        obs = env.reset("carrot_on_plate", 0)
        assert obs.joint_names[:6] == ["waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate"]
        assert obs.images["primary"].shape == (64, 64, 3) and obs.images["wrist"].std() > 1
        np.testing.assert_allclose(obs.ee_pose[:3], env.cfg.home_ee_pos, atol=0.01)
        pos_err, _ = _track(env, n=10)
        assert pos_err < 0.01, f"swapped robot EE error {pos_err * 100:.2f} cm"
        assert not env.warnings()
    finally:
        env.close()


def test_hold_keeps_the_commanded_joints():
    """`hold` (what sim_node does without a fresh chunk) keeps the arm still, also after random
    moves that leave the commanded pose at the workspace edge."""
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv

    env = SimEnv(SimConfig(render=False))
    env.reset("carrot_on_plate", 3)
    rng = np.random.default_rng(0)
    for _ in range(15):
        env.step(np.concatenate([rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.3, 0.3, 3), [1.0]]))
    for _ in range(3):  # let the last move settle
        env.hold()
    q0 = env.observe().joint_positions[:6].copy()
    for _ in range(10):
        obs, _, _ = env.hold()
    assert np.abs(obs.joint_positions[:6] - q0).max() < 2e-3
    env.close()
