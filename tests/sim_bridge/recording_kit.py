"""Helpers for the recovery-demo tests: an env that logs what it executes, and a bag's action
labels read with rosbags (not mix3d's own reader)."""
from __future__ import annotations

import numpy as np
from rosbags.highlevel import AnyReader

from mix3d_core import contract
from mix3d_core.contract import mix3d_typestore


def bag_labels(bag) -> np.ndarray:
    """[T, 7] the bag's action chunks (one step each)."""
    with AnyReader([bag], default_typestore=mix3d_typestore()) as r:
        return np.array([contract.action_chunk_to_array(r.deserialize(d, c.msgtype))[0]
                         for c, _, d in r.messages() if c.topic == contract.ACTION_TOPIC])


class RecordingEnv:
    """The real env, logging what it is asked to execute."""

    def __init__(self, env) -> None:
        self.env, self.executed = env, []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, action):
        self.executed.append(np.array(action, copy=True))
        return self.env.step(action)
