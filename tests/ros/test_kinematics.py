"""mix3d_ros.kinematics: mink IK on the sim's arm and on the Menagerie WidowX 250 s, checked
against MuJoCo's own forward kinematics of the unmodified description; joint and velocity limits
hold on every solution; URDF limits are read; bad descriptions fail as bad input."""
from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from mix3d_core import contract
from mix3d_ros.kinematics import ArmKinematics, rpy_to_mat, rotation_angle

REPO = Path(__file__).resolve().parents[2]
SIM_ARM = REPO / "sim_bridge" / "sim_bridge" / "assets" / "wx250s_like.xml"
MENAGERIE = REPO.parent / "shared" / "robots" / "trossen_wx250s" / "wx250s.xml"  # beside the checkout, if there
OFFSET = np.array([0.105, 0.0, 0.0])
# a top-down grasping pose and the sim's home pose (near the wrist singularity)
Q_DOWN = np.array([0.0, -0.5, 0.5, 0.0, 1.5, 0.0])
Q_HOME = np.array([0.0, -0.96, 1.16, 0.0, -0.3, 0.0])

MODELS = [pytest.param(SIM_ARM, id="sim_wx250s_like"),
          pytest.param(MENAGERIE, id="menagerie_wx250s",
                       marks=pytest.mark.skipif(not MENAGERIE.is_file(), reason=f"Menagerie wx250s model not found at {MENAGERIE}"))]


def reference_fk(path: Path, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The gripper point (gripper_link at OFFSET) by MuJoCo on the description as it is."""
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    for name, value in zip(contract.ARM_JOINT_NAMES, q):
        data.joint(name).qpos = value
    mujoco.mj_kinematics(model, data)
    body = next(model.body(i) for i in range(model.nbody) if model.body(i).name.split("/")[-1] == "gripper_link")
    R = data.xmat[body.id].reshape(3, 3)
    return data.xpos[body.id] + R @ OFFSET, R


@pytest.mark.parametrize("path", MODELS)
def test_ik_round_trip_against_mujoco_fk(path):
    kin = ArmKinematics(path, contract.ARM_JOINT_NAMES)
    kin.set_velocity_limits(np.full(6, 3.14))
    rng = np.random.default_rng(0)
    for q_seed in (Q_DOWN, Q_HOME):
        for _ in range(25):
            # a reachable target one control step away: the pose of a nearby joint vector
            target_q = np.clip(q_seed + rng.uniform(-0.15, 0.15, 6), kin.lower, kin.upper)
            pos, rot = reference_fk(path, target_q)
            result = kin.ik(pos, rot, q_seed, 0.2)
            got_pos, got_rot = reference_fk(path, result.q)
            assert np.linalg.norm(got_pos - pos) < 2e-3, (q_seed, target_q, result)
            assert rotation_angle(got_rot, rot) < 0.02, (q_seed, target_q, result)
            assert result.pos_error == pytest.approx(np.linalg.norm(got_pos - pos), abs=1e-9)
    # its own FK agrees with MuJoCo's on the full description (the base sits at the origin)
    for q in (Q_DOWN, Q_HOME, rng.uniform(kin.lower, kin.upper)):
        p_ref, R_ref = reference_fk(path, q)
        p, R = kin.fk(q)
        np.testing.assert_allclose(p, p_ref, atol=1e-9)
        np.testing.assert_allclose(R, R_ref, atol=1e-9)


@pytest.mark.parametrize("path", MODELS)
def test_joint_and_velocity_limits_hold_on_every_solution(path):
    kin = ArmKinematics(path, contract.ARM_JOINT_NAMES)
    v = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])
    kin.set_velocity_limits(v)
    dt = 0.2
    rng = np.random.default_rng(1)
    pos0, rot0 = kin.fk(Q_DOWN)
    far = 0
    for _ in range(30):
        # targets from near to out of reach within one step
        target = pos0 + rng.uniform(-0.2, 0.2, 3)
        rot = rpy_to_mat(rng.uniform(-1.0, 1.0, 3)) @ rot0
        result = kin.ik(target, rot, Q_DOWN, dt)
        assert np.all(result.q >= kin.lower) and np.all(result.q <= kin.upper)
        assert np.all(np.abs(result.q - Q_DOWN) <= v * dt + 1e-9), result.q - Q_DOWN
        far += result.pos_error > 2e-3
    assert far > 10  # most of these were not reachable in one step: the limits, not luck, held
    # a joint at its upper limit pushed further stays at it
    q = Q_DOWN.copy()
    q[4] = kin.upper[4] - 0.02
    pos, rot = kin.fk(q)
    pitch_more = rpy_to_mat([0.0, 0.4, 0.0]) @ rot  # wrist_angle turns the gripper about base y
    result = kin.ik(pos, pitch_more, q, dt)
    assert result.q[4] <= kin.upper[4] and result.rot_error > 0.02


def test_mjcf_has_no_velocity_limits_and_ik_needs_them():
    kin = ArmKinematics(SIM_ARM, contract.ARM_JOINT_NAMES)
    assert np.all(np.isnan(kin.velocity)) and kin.site == "gripper_site"
    with pytest.raises(RuntimeError, match="set_velocity_limits"):
        kin.ik(np.zeros(3), np.eye(3), Q_DOWN, 0.2)
    with pytest.raises(ValueError, match="positive"):
        kin.set_velocity_limits([1.0, 1.0, 1.0, 1.0, 1.0, 0.0])


URDF = """<robot name="two_link">
  <link name="base"/>
  <link name="l1"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><mesh filename="package://nowhere/l1.stl"/></geometry></visual></link>
  <link name="l2"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-1.5" upper="1.5" velocity="0.7" effort="1"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/><origin xyz="0.3 0 0"/><axis xyz="0 0 1"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="l2"/><child link="tool"/><origin xyz="0.2 0 0"/></joint>
</robot>
"""


def test_urdf_limits_fixed_links_and_missing_meshes(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(URDF)
    kin = ArmKinematics(path, ["j1", "j2"], ee_site="tip", ee_body="tool", ee_offset=(0.0, 0.0, 0.0))
    np.testing.assert_allclose(kin.velocity[0], 0.7)
    assert np.isnan(kin.velocity[1])  # continuous: no <limit>
    assert kin.lower[0] == -1.5 and kin.upper[0] == 1.5 and np.isinf(kin.lower[1]) and np.isinf(kin.upper[1])
    pos, _ = kin.fk([0.0, 0.0])
    np.testing.assert_allclose(pos, [0.5, 0.0, 0.0], atol=1e-9)  # the fixed-joint link is kept
    pos, _ = kin.fk([np.pi / 2, 0.0])
    np.testing.assert_allclose(pos, [0.0, 0.5, 0.0], atol=1e-9)


def test_rpy_is_the_ros_convention():
    r, p, y = 0.3, -0.2, 1.1
    Rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    Ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    Rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(rpy_to_mat([r, p, y]), Rz @ Ry @ Rx, atol=1e-12)


def test_bad_descriptions_are_bad_input(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody>")
    with pytest.raises(ValueError, match="not valid XML"):
        ArmKinematics(bad, contract.ARM_JOINT_NAMES)
    with pytest.raises(ValueError, match="no hinge or slide joint 'elbow_2'"):
        ArmKinematics(SIM_ARM, ["waist", "elbow_2"])
    with pytest.raises(ValueError, match="no body named 'hand'"):
        ArmKinematics(SIM_ARM, contract.ARM_JOINT_NAMES, ee_site="tcp", ee_body="hand")
    with pytest.raises(ValueError, match="moves with a joint"):
        ArmKinematics(SIM_ARM, contract.ARM_JOINT_NAMES, base_frame="wrist_link")
