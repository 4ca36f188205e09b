"""policy_node's flow-sampling parameters over a live rclpy graph on loopback: `noise_scale` reaches
the sampler. With random noise (noise_seed -1) the same observation content at two stamps gives two
different chunks at the checkpoint's scale (1), and the same chunk at noise_scale 0."""
from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest

from mix3d_core.contract import action_chunk_to_array
from mix3d_ros import transport as tr
from mix3d_ros.graph.graph_tools import Probe, fake_observation, node_command, save_tiny_checkpoint, stop_processes

pytestmark = [pytest.mark.ros, pytest.mark.slow]
S = 1_000_000_000
OBS, CHUNK = "/sampling_test/observation", "/sampling_test/chunk"


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_tiny_checkpoint(str(tmp_path_factory.mktemp("ckpt") / "tiny"), seed=6)


def _two_chunks(checkpoint, tmp_path, noise_scale: float) -> list[np.ndarray]:
    """Chunks of policy_node for one observation's content published at two stamps."""
    params = {"checkpoint": checkpoint, "threads": 1, "noise_seed": -1, "noise_scale": noise_scale,
              "observation_topic": OBS, "action_topic": CHUNK, "instruction": "put the cube in the bowl"}
    log = open(tmp_path / f"policy_node_{noise_scale}.log", "w")
    proc = subprocess.Popen(node_command("policy_node", None, params, str(tmp_path)), start_new_session=True,
                            stdout=log, stderr=subprocess.STDOUT, env=os.environ | {"OMP_NUM_THREADS": "1"})
    try:
        with Probe("sampling_probe") as probe:
            probe.listen(tr.TRAJECTORY, CHUNK, tr.qos_reliable(10))
            pub = tr.RawPublisher(probe.node, tr.OBSERVATION, OBS, tr.qos_reliable(10))
            stamps = iter(range(100, 10_000))
            # until the node is up: the first chunk answers whichever observation it got first
            def warm() -> bool:
                pub.publish(fake_observation(next(stamps) * S, seed=0))
                return bool(probe.get(CHUNK))
            ok = probe.wait_for(warm, timeout=120)
            assert ok and proc.poll() is None, (tmp_path / f"policy_node_{noise_scale}.log").read_text()[-3000:]
            probe.clear()
            chunks = []
            for stamp in (20_000 * S, 30_000 * S):  # after the warm-up's: stamps must not go back
                pub.publish(fake_observation(stamp, seed=0))
                assert probe.wait_for(lambda: any(tr.stamp_ns(c.header.stamp) == stamp for c in probe.get(CHUNK)), 60)
                chunks += [action_chunk_to_array(c) for c in probe.get(CHUNK) if tr.stamp_ns(c.header.stamp) == stamp]
            return chunks
    finally:
        stop_processes([proc])


def test_noise_scale_parameter_reaches_the_sampler(checkpoint, tmp_path):
    a, b = _two_chunks(checkpoint, tmp_path, -1.0)  # the checkpoint's scale: 1
    assert not np.allclose(a, b)
    a0, b0 = _two_chunks(checkpoint, tmp_path, 0.0)
    np.testing.assert_array_equal(a0, b0)
    assert not np.allclose(a0, a)
