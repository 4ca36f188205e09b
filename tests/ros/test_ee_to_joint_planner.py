"""mix3d_ros.ee_to_joint: end-effector chunks -> joint trajectories with the sim's native
semantics (deltas on the commanded pose, point k commanded from k * dt, point 0 at first_point_time), the start pose of a
replacing chunk, every safety rule applied and counted, and the invariants: joint targets inside
the joint limits, joint steps inside the velocity limits, the end effector inside the box."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mix3d_core import contract
from mix3d_ros.ee_to_joint import EEToJointPlanner, GripperMap, chunk_dt
from mix3d_ros.kinematics import ArmKinematics, IKResult, rotation_angle, rpy_to_mat
from mix3d_core.robot.safety import SafetyFilter, SafetyLimits

SIM_ARM = Path(__file__).resolve().parents[2] / "sim_bridge" / "sim_bridge" / "assets" / "wx250s_like.xml"
Q_DOWN = np.array([0.0, -0.5, 0.5, 0.0, 1.5, 0.0])  # top down, EE at about (0.19, 0, 0.18)
DT = 0.2
WX_GRIPPER = GripperMap(("left_finger",), (0.037,), (0.015,))


def make(limits: SafetyLimits | None = None, kin_cls=ArmKinematics):
    safety = SafetyFilter(limits or SafetyLimits())
    kin = kin_cls(SIM_ARM, contract.ARM_JOINT_NAMES)
    return EEToJointPlanner(kin, safety, WX_GRIPPER), kin, safety


def chunk(n=16, d=(0.0,) * 6, g=1.0) -> np.ndarray:
    return np.tile(np.r_[d, g], (n, 1)).astype(np.float64)


def test_timing_names_and_the_sims_delta_semantics():
    planner, kin, safety = make()
    rng = np.random.default_rng(0)
    acts = np.c_[rng.uniform(-0.03, 0.03, (16, 3)), rng.uniform(-0.15, 0.15, (16, 3)), rng.uniform(0, 1, 16)]
    plan = planner.plan(acts, stamp=9.9, now=10.0, dt=DT, q_measured=Q_DOWN)
    np.testing.assert_allclose(plan.times, np.r_[0.01, np.arange(1, 16) * DT])
    assert plan.arm_joints == contract.ARM_JOINT_NAMES and plan.gripper_joints == ("left_finger",)
    assert plan.arm.shape == (16, 6) and plan.gripper.shape == (16, 1) and not plan.hold
    np.testing.assert_allclose(plan.gripper[:, 0], 0.015 + acts[:, 6] * 0.022)
    q_prev = Q_DOWN
    for k, a in enumerate(acts):  # each point: the commanded pose of the point before, moved by its delta
        pos, rot = kin.fk(q_prev)
        got_pos, got_rot = kin.fk(plan.arm[k])
        assert np.linalg.norm(got_pos - (pos + a[:3])) < 2e-3, k
        assert rotation_angle(got_rot, rpy_to_mat(a[3:6]) @ rot) < 0.02, k
        q_prev = plan.arm[k]
    assert planner.snapshot()["ik_unreachable"] == 0 and sum(safety.snapshot().values()) == 0
    # one-point chunks are one control step; uneven times are refused
    assert chunk_dt([0.0], 0.2) == 0.2 and chunk_dt([0.0, 0.1, 0.2], 0.2) == pytest.approx(0.1)
    for bad in ([], [0.0, 0.2, 0.5], [0.0, 0.0]):
        with pytest.raises(ValueError):
            chunk_dt(bad, 0.2)


def test_a_new_chunk_starts_from_what_is_commanded_now():
    planner, kin, _ = make()
    a = planner.plan(chunk(d=(0.03, 0.0, 0.0, 0.0, 0.0, 0.0)), 0.0, 0.0, DT, Q_DOWN)
    # 0.5 s later, the JTC is between point 2 (0.4 s) and point 3 (0.6 s): linear, positions only
    now = 0.5
    expect = 0.5 * (a.arm[2] + a.arm[3])
    np.testing.assert_allclose(planner.commanded(now), expect, atol=1e-12)
    measured = expect - 0.05  # a servo lagging behind: what is commanded wins
    b = planner.plan(chunk(n=4), now - 0.1, now, DT, measured)
    np.testing.assert_allclose(b.arm[0], expect, atol=2e-3)  # a zero delta keeps the commanded pose
    pos_b, _ = kin.fk(b.arm[-1])
    np.testing.assert_allclose(pos_b, kin.fk(expect)[0], atol=2e-3)
    assert np.max(np.abs(b.arm[0] - measured)) > 0.03
    np.testing.assert_allclose(planner.commanded(now + 10.0), b.arm[-1])  # finished: its last point
    # after a hold, the next chunk starts from the measured joints
    hold = planner.hold(now + 10.0, measured)
    assert hold.hold and hold.arm.shape == (1, 6) and hold.gripper is None
    np.testing.assert_allclose(hold.arm[0], measured)
    assert planner.commanded(now + 10.0) is None
    c = planner.plan(chunk(n=2), now + 10.0, now + 10.0, DT, measured)
    np.testing.assert_allclose(c.arm[0], measured, atol=2e-3)


def test_dropped_chunks_are_counted_under_their_rule():
    planner, _, safety = make()
    nan = chunk()
    nan[3, 2] = np.nan
    assert planner.plan(nan, 0.0, 0.0, DT, Q_DOWN) is None and planner.last_drop == "nonfinite"
    assert planner.plan(chunk(), 0.0, 1.5, DT, Q_DOWN) is None and planner.last_drop == "too_old"
    assert planner.plan(chunk(), 0.0, 0.0, DT, None) is None and planner.last_drop == "no_joint_state"
    safety.set_estop(True)
    assert planner.plan(chunk(), 0.0, 0.0, DT, Q_DOWN) is None and planner.last_drop == "estop_drops"
    counts = safety.snapshot()
    assert (counts["nonfinite"], counts["too_old"], counts["estop_drops"]) == (1, 1, 1)
    assert planner.snapshot()["no_joint_state"] == 1
    safety.set_estop(False)
    assert planner.plan(chunk(), 0.0, 0.0, DT, Q_DOWN) is not None


def test_step_workspace_and_gripper_rules():
    planner, kin, safety = make()
    p0, _ = kin.fk(Q_DOWN)
    plan = planner.plan(chunk(n=1, d=(0.3, 0.0, 0.0, 0.0, 0.0, 0.0), g=1.7), 0.0, 0.0, DT, Q_DOWN)
    moved = np.linalg.norm(kin.fk(plan.arm[0])[0] - p0)
    assert safety.snapshot()["ee_speed_clamps"] == 1 and moved == pytest.approx(0.08, abs=2e-3)
    assert planner.snapshot()["gripper_clamps"] == 1 and plan.gripper[0, 0] == pytest.approx(0.037)
    # pushed down through the table: the targets stop at the box floor, and so does the arm
    planner.forget()
    plan = planner.plan(chunk(n=12, d=(0.0, 0.0, -0.05, 0.0, 0.0, 0.0)), 0.0, 0.0, DT, Q_DOWN)
    z = np.array([kin.fk(q)[0][2] for q in plan.arm])
    lo = SafetyLimits().workspace_min[2]
    assert safety.snapshot()["workspace_clamps"] >= 8 and np.all(z >= lo - 1e-9) and z[-1] < lo + 2e-3


class WildIK(ArmKinematics):
    """An IK that ignores every limit: what reaches the joint clamps must still come out safe."""

    def ik(self, pos, rot, q_init, dt):
        return IKResult(q=np.asarray(q_init) + np.array([3.0, -3.0, 3.0, 0.0, 3.0, 0.0]), pos_error=0.0,
                        rot_error=0.0, iterations=1)


def test_joint_limit_and_velocity_clamps_catch_what_the_ik_lets_through():
    planner, kin, safety = make(SafetyLimits(max_joint_velocity=1.0), kin_cls=WildIK)
    plan = planner.plan(chunk(n=8), 0.0, 0.0, DT, Q_DOWN)
    counts = safety.snapshot()
    assert counts["velocity_clamps"] == 8 and counts["joint_limit_clamps"] >= 1
    steps = np.diff(np.vstack([Q_DOWN, plan.arm]), axis=0)
    assert np.all(np.abs(steps) <= 1.0 * DT + 1e-12)
    assert np.all(plan.arm >= kin.lower) and np.all(plan.arm <= kin.upper)
    # a measured start outside the limits is pulled in before planning (counted)
    planner, kin, safety = make()
    q = Q_DOWN.copy()
    q[4] = kin.upper[4] + 0.05
    plan = planner.plan(chunk(n=2), 0.0, 0.0, DT, q)
    assert safety.snapshot()["joint_limit_clamps"] >= 1 and np.all(plan.arm <= kin.upper)


def test_unreachable_targets_are_counted_and_the_joint_speed_holds():
    planner, kin, safety = make(SafetyLimits(max_joint_velocity=0.5))
    plan = planner.plan(chunk(n=4, d=(0.0, 0.0, 0.0, 0.45, 0.0, 0.0)), 0.0, 0.0, DT, Q_DOWN)
    assert planner.snapshot()["ik_unreachable"] >= 1
    steps = np.diff(np.vstack([Q_DOWN, plan.arm]), axis=0)
    assert np.all(np.abs(steps) <= 0.5 * DT + 1e-9) and np.abs(steps).max() > 0.05
    assert safety.snapshot()["velocity_clamps"] == 0  # the IK kept it; the clamp had nothing to cut


def test_hold_once_when_chunks_stop():
    planner, _, safety = make()
    assert planner.tick(100.0, Q_DOWN) is None  # nothing commanded: nothing to hold
    planner.plan(chunk(), 0.0, 0.0, DT, Q_DOWN)
    assert planner.tick(0.4, Q_DOWN) is None  # within hold_after (0.5 s)
    measured = Q_DOWN + 0.01
    hold = planner.tick(0.6, measured)
    assert hold is not None and hold.hold and safety.snapshot()["holds"] == 1
    np.testing.assert_allclose(hold.arm, measured[None])
    np.testing.assert_allclose(hold.times, [planner.hold_time])
    assert planner.tick(0.7, measured) is None and safety.snapshot()["holds"] == 1


def test_random_chunks_never_leave_the_limits_or_the_box():
    limits = SafetyLimits(max_joint_velocity=2.0)
    planner, kin, safety = make(limits)
    rng = np.random.default_rng(3)
    q_measured, now = Q_DOWN, 0.0
    lo, hi = np.array(limits.workspace_min), np.array(limits.workspace_max)
    for _ in range(12):
        acts = np.c_[rng.normal(0.0, 0.06, (16, 3)), rng.normal(0.0, 0.3, (16, 3)), rng.uniform(-0.5, 1.5, 16)]
        start = planner.commanded(now)
        q_measured = q_measured if start is None else start  # the arm tracks what is commanded
        start = q_measured
        plan = planner.plan(acts, now, now, DT, q_measured)
        qs = np.vstack([start, plan.arm])
        assert np.all(plan.arm >= kin.lower) and np.all(plan.arm <= kin.upper)
        assert np.all(np.abs(np.diff(qs, axis=0)) <= 2.0 * DT + 1e-9)
        for q in plan.arm:
            p = kin.fk(q)[0]
            assert np.all(p >= lo - 1e-9) and np.all(p <= hi + 1e-9), p
        assert np.all((plan.gripper >= 0.015 - 1e-12) & (plan.gripper <= 0.037 + 1e-12))
        now += 0.6  # replan mid-chunk, as a live policy does
    counts = safety.snapshot()
    assert counts["ee_speed_clamps"] > 0 and counts["workspace_clamps"] > 0


def test_a_chunk_starts_from_the_measured_joints_when_the_arm_is_far_from_the_command():
    """The arm was moved (a reset, a collision, a hand): resync_tolerance away from what is
    commanded, the next chunk starts where the arm is, and the resync is counted."""
    planner, kin, _ = make()
    planner.plan(chunk(d=(0.03, 0.0, 0.0, 0.0, 0.0, 0.0)), 0.0, 0.0, DT, Q_DOWN)
    moved = planner.commanded(0.5) + np.r_[0.5, 0.0, 0.0, 0.0, 0.0, 0.0]  # waist 0.5 rad off
    b = planner.plan(chunk(n=4), 0.4, 0.5, DT, moved)
    np.testing.assert_allclose(b.arm[0], moved, atol=2e-3)  # a zero delta holds where the arm is
    assert planner.snapshot()["resyncs"] == 1


def test_only_the_points_due_before_the_hold_are_planned():
    safety = SafetyFilter(SafetyLimits())
    kin = ArmKinematics(SIM_ARM, contract.ARM_JOINT_NAMES)
    # the node's horizon: hold_after 0.5 s + its 0.05 s timer; points 0.01, 0.2, 0.4 and 0.6 s
    planner = EEToJointPlanner(kin, safety, WX_GRIPPER, plan_horizon=0.55)
    full = make()[0].plan(chunk(d=(0.01, 0.0, 0.0, 0.0, 0.0, 0.0)), 0.0, 0.0, DT, Q_DOWN)
    plan = planner.plan(chunk(d=(0.01, 0.0, 0.0, 0.0, 0.0, 0.0)), 0.0, 0.0, DT, Q_DOWN)
    np.testing.assert_allclose(plan.times, [0.01, 0.2, 0.4, 0.6])
    np.testing.assert_allclose(plan.arm, full.arm[:4])  # the same points as the whole chunk's first four
    assert plan.gripper.shape == (4, 1) and planner.points_needed(2, DT) == 2
    assert planner.points_needed(64, 0.02) == 29  # floor(0.55 / 0.02) + 2


class StopOnThirdIK(ArmKinematics):
    """An IK during whose third solve the e-stop is engaged (as the node's safety thread does)."""

    safety: SafetyFilter

    def ik(self, pos, rot, q_init, dt):
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls == 3:
            self.safety.set_estop(True)
        return super().ik(pos, rot, q_init, dt)


def test_an_estop_during_planning_abandons_the_plan():
    planner, kin, safety = make(kin_cls=StopOnThirdIK)
    kin.safety = safety
    assert planner.plan(chunk(), 0.0, 0.0, DT, Q_DOWN) is None and planner.last_drop == "estop_drops"
    assert kin.calls == 3 and safety.snapshot()["estop_drops"] == 1  # no IK after the stop
    assert planner.commanded(0.0) is None  # nothing is commanded: the hold stands


def test_over_long_and_future_stamped_chunks_are_dropped_unplanned():
    planner, kin, safety = make(SafetyLimits(max_chunk_points=16))
    assert planner.plan(chunk(n=17), 0.0, 0.0, DT, Q_DOWN) is None and planner.last_drop == "too_long"
    assert planner.plan(chunk(), 60.0, 0.0, DT, Q_DOWN) is None and planner.last_drop == "too_new"
    assert planner.plan(chunk(), 0.05, 0.0, DT, Q_DOWN) is not None  # within max_future (0.1 s)
    counts = safety.snapshot()
    assert (counts["too_long"], counts["too_new"]) == (1, 1) and planner.commanded(0.0) is not None
