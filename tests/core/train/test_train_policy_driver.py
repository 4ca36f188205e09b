"""Policy-in-the-loop demos (`mix3d_core.train.policy_driver`): settings, which steps the policy
drives, and how its chunks are planned; no sim needed."""
from __future__ import annotations

import numpy as np
import pytest

from mix3d_core.train.policy_driver import DriverConfig, PolicyDriver


class _Policy:
    """A ChunkPolicy whose chunk for a plan at step s is [s, s+1, ...] in every action dimension."""

    def __init__(self, horizon: int = 8, execute_steps: int | None = None) -> None:
        self.horizon, self.execute_steps = horizon, execute_steps
        self.plans: list[float] = []
        self.resets: list[int] = []

    def reset(self, task, instruction, seed) -> None:
        self.resets.append(seed)

    def plan(self, obs) -> np.ndarray:
        self.plans.append(obs)
        return np.stack([np.full(7, obs + i, dtype=float) for i in range(self.horizon)])  # [T, 7]


class _Expert:
    def __init__(self, perturbable: bool = True) -> None:
        self.perturbable = perturbable


def _run(driver, expert, steps, seed=0):
    driver.reset("t", "do it", seed)
    label = np.full(7, -1.0)
    out = [driver.action(s, float(s), label, expert) for s in range(steps)]  # obs = the step
    return np.array([a for a, _ in out]), np.array([d for _, d in out])


@pytest.mark.parametrize("kw", [{"prob": 0.0}, {"prob": 1.5}, {"prob": 0.5, "execute_steps": 0}])
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError):
        DriverConfig(**kw)


def test_the_policy_drives_with_its_own_planned_actions_only_where_allowed():
    policy = _Policy(horizon=8)
    acts, drove = _run(PolicyDriver(policy, DriverConfig(prob=1.0, execute_steps=3)), _Expert(True), 7)
    assert drove.all()
    # re-planned every 3 steps from the live observation, each action the chunk's own for its step
    assert policy.plans == [0.0, 3.0, 6.0]
    np.testing.assert_array_equal(acts[:, 0], np.arange(7))
    acts, drove = _run(PolicyDriver(_Policy(), DriverConfig(prob=1.0)), _Expert(False), 5)
    assert not drove.any() and (acts == -1.0).all()  # the expert's label, where it does not allow it


def test_rate_follows_the_probability_and_the_seed_fixes_the_steps():
    driver = PolicyDriver(_Policy(), DriverConfig(prob=0.3))
    _, a = _run(driver, _Expert(), 3000, seed=4)
    _, b = _run(driver, _Expert(), 3000, seed=4)
    _, c = _run(driver, _Expert(), 3000, seed=5)
    assert 0.27 < a.mean() < 0.33
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert driver.policy.resets == [4, 4, 5]


def test_the_checkpoints_k_is_used_unless_the_config_gives_one():
    assert PolicyDriver(_Policy(horizon=16, execute_steps=4), DriverConfig()).executor.k == 4
    assert PolicyDriver(_Policy(horizon=16, execute_steps=4), DriverConfig(execute_steps=2)).executor.k == 2
    assert PolicyDriver(_Policy(horizon=16), DriverConfig()).executor.k == 8


def test_an_expert_that_does_not_say_where_is_refused():
    driver = PolicyDriver(_Policy(), DriverConfig())
    driver.reset("t", "x", 0)
    with pytest.raises(ValueError, match="perturbable"):
        driver.action(0, 0.0, np.zeros(7), object())
