"""JointTrajectoryFollower (ROS-free): a ros2_control JointTrajectoryController's semantics."""
from __future__ import annotations

import numpy as np
import pytest

from sim_bridge.joint_trajectory import JointTrajectoryFollower, TrajectoryRejected

NAMES = ("a", "b", "c")


def _follower(q=(0.0, 0.0, 0.0)) -> JointTrajectoryFollower:
    return JointTrajectoryFollower(NAMES, np.array(q))


def test_holds_the_initial_position_without_a_trajectory():
    f = _follower((0.1, 0.2, 0.3))
    np.testing.assert_array_equal(f.sample(-5.0), [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(f.sample(np.array([0.0, 1e6])), [[0.1, 0.2, 0.3]] * 2)
    assert f.end_time == -np.inf


def test_interpolates_linearly_from_the_command_at_receipt_and_holds_the_last_point():
    f = _follower()
    f.set_trajectory(NAMES, [1.0, 3.0], [[1.0, 2.0, -1.0], [3.0, 2.0, 1.0]], start=None, now=10.0)
    np.testing.assert_allclose(f.sample(10.0), [0, 0, 0])  # the command where it was
    np.testing.assert_allclose(f.sample(10.5), [0.5, 1.0, -0.5])  # half way to point 0
    np.testing.assert_allclose(f.sample(11.0), [1.0, 2.0, -1.0])  # point 0 at its time
    np.testing.assert_allclose(f.sample(12.0), [2.0, 2.0, 0.0])  # between the points
    for t in (13.0, 14.0, 100.0):  # after the end: the last point, held
        np.testing.assert_allclose(f.sample(t), [3.0, 2.0, 1.0])
    assert f.end_time == 13.0 and f.counts["accepted"] == 1 and f.counts["replaced"] == 0


def test_joints_are_matched_by_name_in_any_order():
    f = _follower()
    f.set_trajectory(("c", "a", "b"), [1.0], [[3.0, 1.0, 2.0]], start=None, now=0.0)
    np.testing.assert_allclose(f.sample(1.0), [1.0, 2.0, 3.0])


def test_a_new_trajectory_replaces_the_rest_of_the_old_one_from_where_the_command_is():
    f = _follower()
    f.set_trajectory(NAMES, [2.0], [[2.0, 0.0, 0.0]], start=None, now=0.0)
    q_mid = f.sample(1.0)  # half way: [1, 0, 0]
    f.set_trajectory(NAMES, [1.0], [[1.0, 4.0, 0.0]], start=None, now=1.0)
    np.testing.assert_allclose(f.sample(1.0), q_mid)  # no jump at the replacement
    np.testing.assert_allclose(f.sample(1.5), [1.0, 2.0, 0.0])
    np.testing.assert_allclose(f.sample(5.0), [1.0, 4.0, 0.0])  # the old target is gone
    assert f.counts["replaced"] == 1 and f.counts["accepted"] == 2
    f.set_trajectory(NAMES, [1.0], [[0.0, 0.0, 0.0]], start=None, now=9.0)  # the old one had ended
    assert f.counts["replaced"] == 1


def test_a_stamped_start_is_a_time_on_the_clock():
    f = _follower()
    # received at 1, starts at 3: ramp from the command at receipt to point 0 due at 3 + 1
    f.set_trajectory(NAMES, [1.0, 2.0], [[3.0, 0, 0], [6.0, 0, 0]], start=3.0, now=1.0)
    np.testing.assert_allclose(f.sample(1.0), [0, 0, 0])
    np.testing.assert_allclose(f.sample(2.5), [1.5, 0, 0])
    np.testing.assert_allclose(f.sample(4.0), [3.0, 0, 0])
    np.testing.assert_allclose(f.sample(4.5), [4.5, 0, 0])
    # started in the past: the command joins the trajectory where it is now
    f.set_trajectory(NAMES, [0.0, 2.0], [[0.0, 0, 0], [2.0, 0, 0]], start=9.0, now=10.0)
    np.testing.assert_allclose(f.sample(10.0), [1.0, 0, 0])
    np.testing.assert_allclose(f.sample(11.0), [2.0, 0, 0])


def test_point_zero_at_time_zero_is_commanded_at_once():
    f = _follower()
    f.set_trajectory(NAMES, [0.0, 1.0], [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]], start=None, now=5.0)
    np.testing.assert_allclose(f.sample(5.0), [1.0, 1.0, 1.0])
    np.testing.assert_allclose(f.sample(5.5), [1.5, 1.5, 1.5])


@pytest.mark.parametrize("names, times, positions, start, cause", [
    (("a", "b"), [1.0], [[0, 0]], None, "joint_names"),  # one missing
    (("a", "b", "x"), [1.0], [[0, 0, 0]], None, "joint_names"),  # one unknown
    (("a", "b", "b"), [1.0], [[0, 0, 0]], None, "joint_names"),  # one twice
    (NAMES, [], [], None, "empty"),
    (NAMES, [1.0], [[0, 0]], None, "width"),
    (NAMES, [1.0, 2.0], [[0, 0, 0], [0, np.nan, 0]], None, "nonfinite"),
    (NAMES, [1.0], [[np.inf, 0, 0]], None, "nonfinite"),
    (NAMES, [1.0, 1.0], [[0, 0, 0], [1, 1, 1]], None, "times"),  # not strictly increasing
    (NAMES, [2.0, 1.0], [[0, 0, 0], [1, 1, 1]], None, "times"),
    (NAMES, [-1.0, 1.0], [[0, 0, 0], [1, 1, 1]], None, "times"),
    (NAMES, [1.0], [[1, 1, 1]], 2.0, "expired"),  # started at 2, ended at 3, received at 10
])
def test_bad_trajectories_are_rejected_whole_and_the_current_one_goes_on(names, times, positions, start, cause):
    f = _follower()
    f.set_trajectory(NAMES, [2.0], [[2.0, 2.0, 2.0]], start=None, now=9.0)
    with pytest.raises(TrajectoryRejected) as err:
        f.set_trajectory(names, times, positions, start=start, now=10.0)
    assert err.value.cause == cause
    assert f.counts[f"rejected_{cause}"] == 1 and f.counts["accepted"] == 1
    np.testing.assert_allclose(f.sample(11.0), [2.0, 2.0, 2.0])  # the old trajectory, untouched


def test_reset_forgets_the_trajectory():
    f = _follower()
    f.set_trajectory(NAMES, [1.0], [[1.0, 1.0, 1.0]], start=None, now=0.0)
    f.reset(np.array([0.5, 0.5, 0.5]))
    np.testing.assert_array_equal(f.sample(0.5), [0.5, 0.5, 0.5])
    with pytest.raises(ValueError, match="position"):
        f.reset(np.zeros(2))
