"""Recovery demos in the real sim: the scripted expert under kicked actions still succeeds, is
kicked only where it allows it, and the bag keeps its own actions as labels."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from mix3d_core import contract
from mix3d_core.data.episode_index import build_index
from mix3d_core.train.collect import EpisodePlan, record_episode
from mix3d_core.train.perturb import PerturbConfig, episode_rng, executed_action
from sim_bridge.tasks import TASKS
from recording_kit import RecordingEnv, bag_labels  # tests/sim_bridge helper


def _rollout(env, task, seed, cfg):
    """(success, kicks, [(phase, site z, goal z, kicked)])"""
    obs = env.reset(task, seed)
    expert = env.scripted_expert()
    expert.reset()
    rng, log, done, success = episode_rng(seed), [], False, False
    while not done:
        label = expert.act(obs)
        run, kicked = executed_action(label, expert, cfg, rng, env.motion_limits)
        ph = expert._phases[expert._i]
        log.append((ph.name, float(obs.ee_pose[2]), float(ph.pos[2]), kicked))
        obs, success, done = env.step(run)
    return bool(success), sum(k for *_, k in log), log


@pytest.mark.slow
@pytest.mark.parametrize("task", sorted(TASKS))
def test_perturbed_expert_still_succeeds(physics_env, task):
    cfg = PerturbConfig(prob=0.3, radius=0.03)
    results = [_rollout(physics_env, task, seed, cfg) for seed in range(100, 110)]
    assert sum(ok for ok, _, _ in results) >= 9, f"{task}: {[ok for ok, _, _ in results]}"
    assert all(k > 0 for _, k, _ in results)  # every episode was kicked at least once


def test_kicks_land_only_in_free_moves_and_high_descents(physics_env):
    """prob 1 kicks every step the expert allows: none in grasp, lift, release or retreat, none in
    a descent's last 3 cm, and the episode still succeeds."""
    ok, kicks, log = _rollout(physics_env, "carrot_on_plate", 4, PerturbConfig(prob=1.0, radius=0.03))
    assert ok and kicks > 0
    kicked = [(name, z, goal) for name, z, goal, k in log if k]
    assert {name for name, _, _ in kicked} <= {"approach", "carry", "descend", "lower"}
    assert "approach" in {name for name, _, _ in kicked}
    assert all(z > goal + 0.03 for name, z, goal in kicked if name in ("descend", "lower"))
    assert any(name in ("grasp", "lift", "release") and not k for name, _, _, k in log)


def test_bag_keeps_the_experts_labels_while_the_env_runs_the_kicked_actions(tmp_path):
    from mix3d_core.train.collect import make_env

    env = make_env(image_size=32)
    try:
        rec_env = RecordingEnv(env)
        rec = record_episode(rec_env, EpisodePlan("ep", "stack_blocks", 21), tmp_path,
                             perturb=PerturbConfig(prob=0.3, radius=0.03))
        # the same seed, unperturbed: the labels a plain expert would have recorded on its own path
        plain = record_episode(env, EpisodePlan("plain", "stack_blocks", 21), tmp_path)
    finally:
        env.close()
    assert rec.success and plain.success

    got = bag_labels(tmp_path / "ep")
    ran = np.array(rec_env.executed)
    assert got.shape == ran.shape
    differs = np.any(np.abs(got - ran) > 1e-9, axis=1)
    custom = yaml.safe_load((tmp_path / "ep" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["custom_data"]
    assert int(custom["mix3d.perturb_kicked_steps"]) == int(differs.sum()) > 0
    # the kicked steps themselves are listed, and the index flags them (chunks stop after them)
    assert custom["mix3d.altered_steps"] == ",".join(map(str, np.flatnonzero(differs)))
    idx = build_index(tmp_path / "ep", contract.DEFAULT_CAMERAS, 0, cache=False)
    np.testing.assert_array_equal(idx.altered, differs)
    assert custom["mix3d.perturb_prob"] == "0.3" and custom["mix3d.perturb_radius"] == "0.03"
    np.testing.assert_array_equal(got[:, 3:], ran[:, 3:])  # only positions were kicked
    # before the first kick both rollouts are identical; after it the path (and its labels) differ
    first = int(np.argmax(differs))
    plain_labels = bag_labels(tmp_path / "plain")
    np.testing.assert_allclose(got[:first + 1], plain_labels[:first + 1], atol=1e-9)
    assert not np.allclose(got[first + 1:first + 2], plain_labels[first + 1:first + 2])
