"""sim_node's joint_trajectory mode over a real rclpy graph, on the bundled arm and on the
Menagerie WidowX 250s: joint-space JointTrajectory on the controller topics moves the joints to
the commanded positions, linearly in time, and holds them; replacements and rejections."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("mix3d_msgs.msg", reason="mix3d_msgs not built (colcon build in ros2_ws)")

from mix3d_core import contract  # noqa: E402

from sim_graph import DT, from_time, sim_graph, trajectory_msg, wait_for  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]
MENAGERIE = Path(__file__).resolve().parents[3] / "shared" / "robots" / "trossen_wx250s" / "wx250s.xml"
ARM = contract.ARM_JOINT_NAMES
OFFSET = np.array([0.4, 0.2, -0.3, 0.3, 0.2, -0.5])  # rad, from home: every joint moves
CLOSED, OPEN = 0.015, 0.037  # left_finger range (m) in both models
SIM = dict(control_mode="joint_trajectory", task="stack_blocks", seed=3, image_size=32, real_time_factor=2.0,
           max_steps=100000, diagnostics_period=0.25)
MODELS = [pytest.param("", id="bundled"),
          pytest.param(str(MENAGERIE), id="menagerie", marks=pytest.mark.skipif(
              not MENAGERIE.is_file(), reason=f"Menagerie wx250s model not found at {MENAGERIE}"))]


def _moving(probe, t0: float) -> list:
    """Executed actions of the ticks after t0 that followed a trajectory (not holding its end)."""
    return [m for m in list(probe.executed) if from_time(m.header.stamp) >= t0 - 1e-9 and m.header.frame_id != "hold"]


@pytest.mark.parametrize("robot_xml", MODELS)
def test_moves_joints_to_the_commanded_positions_and_holds(robot_xml):
    with sim_graph(robot_xml=robot_xml, **SIM) as (sim, probe):
        # a JTC stand-in takes no action chunks
        wait_for(lambda: probe.node.count_subscribers(contract.ARM_CONTROLLER_TOPIC) == 1, what="arm controller")
        assert probe.node.count_subscribers(contract.GRIPPER_CONTROLLER_TOPIC) == 1
        assert probe.node.count_subscribers(contract.ACTION_TOPIC) == 0
        t0 = probe.reset("stack_blocks", 3)
        q0 = np.array(probe.joints_after(t0).position[:6])
        target = q0 + OFFSET
        order = [5, 3, 1, 0, 2, 4]  # any order: matched by name
        points = np.stack([q0 + 0.5 * OFFSET, target])[:, order]
        probe.arm.publish(trajectory_msg([ARM[i] for i in order], [0.6, 1.2], points))
        probe.gripper.publish(trajectory_msg(["left_finger"], [0.6], [[0.02]]))
        wait_for(lambda: probe.stats().get("arm_accepted") == 1 and probe.stats().get("gripper_accepted") == 1,
                 what="both trajectories accepted")
        t = probe.now()
        done = probe.joints_after(t + 1.2 + 4 * DT)
        np.testing.assert_allclose(done.position[:6], target, atol=0.01)
        assert done.position[6] == pytest.approx(0.02, abs=1e-3) and done.position[7] == pytest.approx(-0.02, abs=1e-3)
        assert list(done.name[:6]) == list(ARM)  # the robot's own joint names
        # executed: the joint_pos action names, the commanded joints, the gripper in [0, 1] from the finger
        moving = _moving(probe, t0)
        assert len(moving) == 6, [from_time(m.header.stamp) - t0 for m in moving]  # 1.2 s = 6 control periods
        assert list(moving[0].joint_names) == list(contract.JOINT_ACTION_NAMES)
        arm = np.array([m.points[0].positions[:6] for m in moving])
        np.testing.assert_allclose(arm[-1], target, atol=1e-9)
        # linear in time: the same step every control period (both segments have the same slope)
        np.testing.assert_allclose(np.diff(arm, axis=0), np.tile(OFFSET * DT / 1.2, (5, 1)), atol=1e-9)
        np.testing.assert_allclose(arm[0], q0 + OFFSET * DT / 1.2, atol=2e-3)  # from the command at receipt
        held = [m for m in list(probe.executed) if m.header.frame_id == "hold" and from_time(m.header.stamp) > t + 1.2]
        assert held and held[-1].points[0].positions[6] == pytest.approx((0.02 - CLOSED) / (OPEN - CLOSED), abs=1e-9)
        # holds the last point
        later = probe.joints_after(from_time(done.header.stamp) + 5 * DT)
        assert np.abs(np.array(later.position[:7]) - np.array(done.position[:7])).max() < 1e-3


def test_replaces_the_rest_and_rejects_bad_trajectories():
    with sim_graph(**SIM) as (sim, probe):
        t0 = probe.reset("stack_blocks", 3)
        q0 = np.array(probe.joints_after(t0).position[:6])
        a, b = q0 + OFFSET, q0 - OFFSET
        probe.arm.publish(trajectory_msg(ARM, [3.0], [a]))  # slow, towards a
        wait_for(lambda: probe.stats().get("arm_accepted") == 1, what="first trajectory")
        probe.joints_after(probe.now() + 4 * DT)
        probe.arm.publish(trajectory_msg(ARM, [1.0], [b]))  # replaced half way: towards b instead
        wait_for(lambda: probe.stats().get("arm_replaced") == 1, what="replacement")
        t = probe.now()
        done = probe.joints_after(t + 1.0 + 4 * DT)
        np.testing.assert_allclose(done.position[:6], b, atol=0.01)
        arm = np.array([m.points[0].positions[:6] for m in _moving(probe, t0)])
        # no jump at the replacement: no step larger than the faster trajectory's
        assert np.abs(np.diff(arm, axis=0)).max() <= (np.abs(b - a) * DT / 1.0).max() + 1e-6

        counts = probe.stats()
        bad = [("arm", trajectory_msg(("base",) + ARM[1:], [1.0], [a]), "joint_names"),  # unknown joint
               ("arm", trajectory_msg(ARM[:5], [1.0], [a[:5]]), "joint_names"),  # one missing
               ("arm", trajectory_msg(ARM, [1.0, 2.0], [a, np.r_[np.nan, a[1:]]]), "nonfinite"),
               ("arm", trajectory_msg(ARM, [1.0, 1.0], [a, a]), "times"),  # not increasing
               ("gripper", trajectory_msg(["right_finger"], [1.0], [[-0.02]]), "joint_names")]  # not driven
        for controller, msg, cause in bad:
            key = f"{controller}_rejected_{cause}"
            getattr(probe, controller).publish(msg)
            probe.wait_counted(key, counts[key], f"rejected {controller} trajectory ({cause})")
            counts[key] += 1
        wait_for(lambda: any(m.name == "sim_node.rejected_arm_trajectory" for m in list(probe.rosout)),
                 what="rejection on /rosout")
        # the node lives on and the arm still holds b
        still = probe.joints_after(probe.now() + 3 * DT)
        np.testing.assert_allclose(still.position[:6], done.position[:6], atol=1e-3)
        assert probe.stats()["arm_accepted"] == 2


@pytest.mark.parametrize("params, match", [
    ({"control_mode": "joint_velocity"}, "control_mode"),
    ({"control_mode": "joint_trajectory", "lockstep": True}, "lockstep"),
    ({"max_age": -1.0}, "max_age"),
    ({"workspace_min": [0.6, -0.4, 0.0]}, "workspace_min"),  # above workspace_max in x
])
def test_bad_parameters_fail_at_start(params, match):
    from sim_bridge.ros.sim_node import SimNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(ValueError, match=match):
            SimNode(context=ctx, image_size=32, **params)
    finally:
        rclpy.shutdown(context=ctx)
