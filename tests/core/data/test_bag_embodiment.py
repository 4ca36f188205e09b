"""Bags carry their robot's embodiment (metadata.yaml custom_data ``mix3d.embodiment``): the writer
stores it, readers and the index return it, a bag without one is the WidowX, and the index builds
the state by the embodiment's layout (by joint name) and refuses data that does not fit it."""
from __future__ import annotations

import numpy as np
import pytest
from embodiment_kit import SO101_JOINTS, SO101_LIKE

from mix3d_core import contract
from mix3d_core.contract import WIDOWX, WIDOWX_JOINT
from mix3d_core.data import BagError, BagReader, EpisodeBagWriter, synthetic
from mix3d_core.data.bag_reader import read_embodiment
from mix3d_core.data.episode_index import build_index

CAMS = ("front", "wrist")


def _legacy_bag(tmp_path, names=contract.EE_ACTION_NAMES, joint_names=contract.JOINT_NAMES, steps=3):
    """A bag as written before bags carried an embodiment (no custom_data key)."""
    with EpisodeBagWriter(tmp_path, "legacy") as w:
        w.meta.pop("embodiment")
        w.start_episode(0, task="t", instruction="i")
        for s in range(steps):
            obs = synthetic.observation(s, joint_names=joint_names)
            t = w.write_observation(obs)
            w.write(contract.ACTION_TOPIC, contract.TRAJECTORY,
                    contract.action_chunk_msg(synthetic.action(s), t, names=names), t)
    return w.path


def test_writer_stores_the_embodiment_and_readers_return_it(tmp_path):
    bag = synthetic.write_episode(tmp_path, "so", steps=3, embodiment=SO101_LIKE)
    assert read_embodiment(bag) == SO101_LIKE
    with BagReader(bag) as r:
        assert r.embodiment == SO101_LIKE
    idx = build_index(bag, CAMS, 0, cache=True)
    assert idx.embodiment == SO101_LIKE and idx.state.shape == (3, 6) and idx.actions.shape == (3, 6)
    np.testing.assert_allclose(idx.state[1], synthetic.state(1, 6), atol=1e-6)
    assert build_index(bag, CAMS, 0, cache=True).embodiment == SO101_LIKE  # from the cached index
    assert read_embodiment(synthetic.write_episode(tmp_path, "wx", steps=2)) == WIDOWX


def test_a_bag_without_an_embodiment_is_the_widowx(tmp_path):
    bag = _legacy_bag(tmp_path)
    assert read_embodiment(bag) == WIDOWX
    idx = build_index(bag, contract.DEFAULT_CAMERAS, 0, cache=False)
    assert idx.embodiment == WIDOWX
    np.testing.assert_allclose(idx.state, np.stack([synthetic.state(s) for s in range(3)]), atol=1e-6)


def test_a_legacy_joint_position_bag_is_the_joint_widowx(tmp_path):
    acts = contract.JOINT_ACTION_NAMES
    assert build_index(_legacy_bag(tmp_path, names=acts), contract.DEFAULT_CAMERAS, 0, cache=False).embodiment \
        == WIDOWX_JOINT


def test_state_follows_the_layout_by_name(tmp_path):
    perm = [3, 0, 7, 1, 6, 2, 5, 4]
    with EpisodeBagWriter(tmp_path, "perm") as w:
        for s in range(2):
            obs = synthetic.observation(s)
            obs.joint_names = [obs.joint_names[i] for i in perm] + ["head_pan"]
            obs.joint_positions = np.r_[obs.joint_positions[perm], 5.0]
            obs.joint_velocities = np.zeros(9)
            t = w.write_observation(obs)
            w.write_action_chunk(synthetic.action(s), t)
    idx = build_index(w.path, contract.DEFAULT_CAMERAS, 0, cache=False)
    np.testing.assert_allclose(idx.state, np.stack([synthetic.state(s) for s in range(2)]), atol=1e-6)


def test_data_that_does_not_fit_the_embodiment_is_refused(tmp_path):
    bag = _legacy_bag(tmp_path, joint_names=SO101_JOINTS + ("a", "b"))
    with pytest.raises(BagError, match=r"does not fit embodiment 'widowx_250s_sim'.*lacks \['waist'.*record or import"):
        build_index(bag, contract.DEFAULT_CAMERAS, 0, cache=False)
    with EpisodeBagWriter(tmp_path, "names", embodiment=SO101_LIKE.with_cameras(contract.DEFAULT_CAMERAS)) as w:
        obs = synthetic.observation(0, joint_names=SO101_JOINTS)
        t = w.write_observation(obs)
        w.write(contract.ACTION_TOPIC, contract.TRAJECTORY, contract.action_chunk_msg(np.zeros(6), t,
                names=[f"j{i}" for i in range(6)]), t)
    with pytest.raises(BagError, match=r"action chunks name \['j0'.*its embodiment 'so101_like'"):
        build_index(w.path, contract.DEFAULT_CAMERAS, 0, cache=False)


def test_a_malformed_embodiment_names_the_bag(tmp_path):
    bag = synthetic.write_episode(tmp_path, "ep", steps=2)
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace('"control_hz":5.0', '"control_hz":-5.0'))
    with pytest.raises(BagError, match=r"ep: metadata.yaml mix3d.embodiment is not a valid embodiment.*control_hz"):
        read_embodiment(bag)
