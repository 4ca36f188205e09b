"""sim_node's wire layer: chunks parsed from the contract codec's messages, and rejected clearly."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from mix3d_core import contract  # noqa: E402
from sim_bridge.ros.wire import chunk_from_msg, seconds_to_ns  # noqa: E402
from sim_bridge.types import EE_ACTION_NAMES  # noqa: E402

DT = 0.2


def _wire(msg):
    """Through CDR and back, as the node receives it."""
    return contract.deserialize(contract.serialize(msg, contract.TRAJECTORY), contract.TRAJECTORY)


def test_codec_chunk_round_trips_into_an_action_chunk():
    actions = np.arange(21, dtype=np.float64).reshape(3, 7) / 100  # [3, 7]
    t_ns = seconds_to_ns(12.345678901)
    chunk = chunk_from_msg(_wire(contract.action_chunk_msg(actions, t_ns, 0.1, EE_ACTION_NAMES)), EE_ACTION_NAMES, DT)
    np.testing.assert_array_equal(chunk.actions, actions)
    assert chunk.dt == pytest.approx(0.1) and chunk.stamp == pytest.approx(12.345678901, abs=1e-9)
    # one point: its dt is the robot's control period
    one = chunk_from_msg(_wire(contract.action_chunk_msg(actions[:1], t_ns, 0.1, EE_ACTION_NAMES)),
                         EE_ACTION_NAMES, DT)
    assert one.dt == DT and one.actions.shape == (1, 7)


@pytest.mark.parametrize("case, match", [
    ("names", "joint_names"), ("empty", "no points"), ("uneven", "i \\* dt"), ("nan", "NaN"), ("width", r"\[T>0, 7\]"),
])
def test_malformed_chunks_are_rejected_with_the_reason(case, match):
    actions, names = np.zeros((3, 7)), EE_ACTION_NAMES
    if case == "names":
        names = tuple(reversed(EE_ACTION_NAMES))
    elif case == "nan":
        actions[1, 2] = np.nan
    msg = contract.action_chunk_msg(actions, 0, DT, names)
    if case == "empty":
        msg.points = []
    elif case == "uneven":
        msg.points[2].time_from_start = contract.duration(0.5)
    elif case == "width":
        msg = contract.action_chunk_msg(np.zeros((3, 6)), 0, DT, EE_ACTION_NAMES[:6])
        msg.joint_names = list(EE_ACTION_NAMES)
    with pytest.raises(ValueError, match=match):
        chunk_from_msg(_wire(msg), EE_ACTION_NAMES, DT)
