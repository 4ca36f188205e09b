"""`mix3d up sim_split` typed as is, with no other argument: the shipped checkpoint, views at its
224 px, and an arm that keeps working across episodes (the sim starts the next one itself)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mix3d_core import contract
from mix3d_ros import transport as tr
from mix3d_ros.graph.graph_tools import Probe

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_up_sim_split_as_typed_moves_the_arm_over_several_episodes(tmp_path):
    # short episodes so that two of them fit in the test; everything else is the profile's
    up = subprocess.Popen([sys.executable, "-m", "mix3d_ros.cli.up", "sim_split", "--set", "sim_node.max_steps=8",
                           "--set", "sim_node.auto_reset_delay=0.4", "--log-dir", str(tmp_path), "--no-standby"],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
                          env=os.environ | {"OMP_NUM_THREADS": "1"})
    try:
        with Probe("up_typed_probe") as probe:
            probe.listen(tr.TRAJECTORY, contract.ACTION_TOPIC, tr.qos_reliable(10))
            probe.listen(contract.EPISODE_EVENT, contract.EPISODE_TOPIC, tr.qos_reliable(10, latched=True))
            probe.listen(tr.OBSERVATION, contract.OBSERVATION_TOPIC, tr.qos_sensor())
            probe.listen(tr.JOINT_STATE, contract.JOINT_STATES_TOPIC, tr.qos_sensor())

            def starts():
                return [m for m in probe.get(contract.EPISODE_TOPIC) if m.event == contract.EVENT_START]

            logs = lambda: "\n".join(p.read_text()[-1500:] for p in tmp_path.glob("*.log"))  # noqa: E731
            assert probe.wait_for(lambda: len(probe.get(contract.ACTION_TOPIC)) >= 3, 300), logs()
            # then a new episode starts by itself, and the policy commands the arm in it too
            n0 = len(starts())
            assert probe.wait_for(lambda: len(starts()) > n0, 120), f"no new episode after {n0}\n{logs()}"
            start = tr.stamp_ns(starts()[n0].header.stamp)
            assert probe.wait_for(lambda: any(tr.stamp_ns(c.header.stamp) > start
                                              for c in probe.get(contract.ACTION_TOPIC)), 120), logs()
            obs = probe.get(contract.OBSERVATION_TOPIC)[-1]
            assert {(t.height, t.width) for t in obs.images} == {(224, 224)}  # the checkpoint's size
            q = np.array([m.position[:6] for m in probe.get(contract.JOINT_STATES_TOPIC)])
            assert np.ptp(q, axis=0).max() > 1e-3, "the arm never moved"
        os.killpg(up.pid, signal.SIGINT)
        out, _ = up.communicate(timeout=15)
        assert "exited with code 2" not in out, out[-3000:]
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
