"""State vectors by an embodiment's layout (mix3d_core.processor.state) and chunk post-processing
by its action space (mix3d_core.processor.actions)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from embodiment_kit import SO101_JOINTS, SO101_LIKE

from mix3d_core import contract
from mix3d_core.contract import WIDOWX
from mix3d_core.processor.actions import embodiment_postprocess


def test_state_assembler_reorders_by_name_and_checks():
    from mix3d_core.processor.state import Rejected, StateAssembler

    q = np.array([0.1, -0.2, 0.3, 0.0, 0.5, -0.6, 0.02, -0.02])
    names = list(contract.JOINT_NAMES)
    perm = [7, 3, 0, 6, 1, 5, 2, 4]
    assemble = StateAssembler(WIDOWX)
    np.testing.assert_array_equal(assemble([names[i] for i in perm] + ["pan"], np.r_[q[perm], 9.0]), q)
    with pytest.raises(Rejected, match=r"lacks \['right_finger'\]") as err:
        assemble(names[:7], q[:7])
    assert err.value.cause == "joint_names"
    with pytest.raises(Rejected, match="outside its limits") as err:
        assemble(names, np.r_[q[:1], 10.0, q[2:]])
    assert err.value.cause == "out_of_limits"
    # recorded data is taken as recorded when limits are off; velocities by layout
    spec = replace(SO101_LIKE, state=SO101_LIKE.state + (contract.StateField("gripper", "velocity"),))
    out = StateAssembler(spec, check_limits=False)(list(SO101_JOINTS), np.arange(6) * 10.0, np.arange(6) + 0.5)
    np.testing.assert_array_equal(out, np.r_[np.arange(6) * 10.0, 5.5])
    with pytest.raises(Rejected, match="no velocities"):
        StateAssembler(spec)(list(SO101_JOINTS), np.zeros(6))


def test_postprocess_clamps_only_an_absolute_gripper():
    chunk = np.array([[0.0] * 6 + [1.3], [0.0] * 6 + [-0.2]])
    np.testing.assert_array_equal(embodiment_postprocess(chunk, WIDOWX)[:, -1], [1.0, 0.0])
    # the SO-101's "gripper" is a joint position (radians here), not a [0, 1] command
    so = np.array([[0.0] * 5 + [1.5]])
    np.testing.assert_array_equal(embodiment_postprocess(so, SO101_LIKE), so)


def test_the_sims_state_is_the_widowx_layout():
    """The 8-D state the shipped policy was trained on (the sim's joint_positions) is what the
    WidowX spec's layout assembles from the sim's joint names."""
    pytest.importorskip("sim_bridge.env")
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv

    from mix3d_core.processor.state import StateAssembler

    env = SimEnv(SimConfig(render=False))
    try:
        obs = env.reset("carrot_on_plate", 3)
        obs, _, _ = env.step(np.array([0.02, 0.0, -0.01, 0.0, 0.05, 0.0, 0.0]))
        state = StateAssembler(WIDOWX)(obs.joint_names, obs.joint_positions, obs.joint_velocities)
        np.testing.assert_array_equal(state, obs.joint_positions)
    finally:
        env.close()
