"""Recovery-demo perturbation (`mix3d_core.train.perturb`): settings, kick geometry, and which
actions are kicked; no sim needed."""
from __future__ import annotations

import numpy as np
import pytest

from mix3d_core.train.perturb import PerturbConfig, episode_rng, executed_action, kick

LIMITS = np.array([0.05] * 3 + [0.3] * 3)


class _Expert:
    def __init__(self, perturbable: bool) -> None:
        self.perturbable = perturbable


@pytest.mark.parametrize("kw", [{"prob": -0.1}, {"prob": 1.5}, {"prob": 0.3, "radius": 0.0},
                                {"prob": 0.3, "radius": 0.5}])
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError):
        PerturbConfig(**kw)


def test_kicks_fill_the_disk_and_keep_z_small():
    cfg = PerturbConfig(prob=1.0, radius=0.03)
    rng = episode_rng(3)
    k = np.array([kick(cfg, rng) for _ in range(4000)])  # [N, 3]
    r = np.linalg.norm(k[:, :2], axis=1)
    assert r.max() <= 0.03 + 1e-12 and np.abs(k[:, 2]).max() <= 0.01 + 1e-12
    # uniform over the disk's area: a quarter of the kicks fall within half the radius
    assert 0.22 < np.mean(r < 0.015) < 0.28
    assert abs(k[:, 0].mean()) < 1e-3 and abs(k[:, 1].mean()) < 1e-3


def test_same_seed_same_kicks_other_seed_other_kicks():
    cfg = PerturbConfig(prob=1.0)
    a, b, c = kick(cfg, episode_rng(11)), kick(cfg, episode_rng(11)), kick(cfg, episode_rng(12))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_only_position_is_kicked_within_limits_and_only_where_allowed():
    label = np.array([0.045, -0.02, 0.0, 0.1, -0.1, 0.05, 1.0])
    cfg = PerturbConfig(prob=1.0, radius=0.03)
    rng = episode_rng(0)
    out, kicked = executed_action(label, _Expert(True), cfg, rng, LIMITS)
    assert kicked and not np.allclose(out[:3], label[:3])
    np.testing.assert_array_equal(out[3:], label[3:])  # rotation and gripper untouched
    assert np.all(np.abs(out[:3]) <= LIMITS[:3])
    same, kicked = executed_action(label, _Expert(False), cfg, rng, LIMITS)
    assert not kicked and same is label
    off, kicked = executed_action(label, object(), PerturbConfig(), rng, None)  # off: no expert check
    assert not kicked and off is label


def test_kick_rate_follows_the_probability():
    cfg = PerturbConfig(prob=0.3)
    rng = episode_rng(5)
    hits = sum(executed_action(np.zeros(7), _Expert(True), cfg, rng, LIMITS)[1] for _ in range(3000))
    assert 0.26 < hits / 3000 < 0.34


def test_an_expert_that_does_not_say_where_is_refused():
    with pytest.raises(ValueError, match="perturbable"):
        executed_action(np.zeros(7), object(), PerturbConfig(prob=0.5), episode_rng(0), LIMITS)
