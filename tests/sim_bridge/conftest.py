"""Shared fixtures for the sim_bridge tests: small, render-free envs unless a test needs pixels."""
from __future__ import annotations

import pytest

from sim_bridge.config import SimConfig
from sim_bridge.env import SimEnv


@pytest.fixture(scope="module")
def physics_env():
    env = SimEnv(SimConfig(render=False))
    yield env
    env.close()


@pytest.fixture(scope="module")
def tiny_env():
    env = SimEnv(SimConfig.preset("tiny", render_depth=True))
    yield env
    env.close()
