"""The four-node split graph and policy_node on the same observations: stamps, rate, equal chunks,
diagnostics, and recovery after geometry_node is killed and restarted. Every link is forced onto
shared memory (`transport: shm`; the tiny preset's messages are under the 1 MB that `auto` sends
that way): the split graph reads its observations into geometry_node, its geometry tokens and its
conditioning as in-place views of the rings, policy_node copies its observations out."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import time

import numpy as np
import pytest

from mix3d_core.contract import action_chunk_to_array
from mix3d_ros import transport as tr
from mix3d_ros.nodes.diagnostics import status_values
from mix3d_ros.shm_link import LinkPublisher
from mix3d_ros.graph.graph_tools import Probe, fake_observation, node_command, save_tiny_checkpoint, stop_processes

pytestmark = [pytest.mark.ros, pytest.mark.slow]

SPLIT_TOPIC, FUSED_TOPIC, OBS_TOPIC = "/mix3d/action_chunk", "/test/policy_chunk", "/mix3d/observation"
S = 1_000_000_000


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    return save_tiny_checkpoint(str(tmp_path_factory.mktemp("ckpt") / "tiny"), seed=3)


def _start(exe, params, log_dir, name=None):
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    log = open(log_dir / f"{name or exe}.log", "w")
    return subprocess.Popen(node_command(exe, name, params, str(log_dir)), start_new_session=True,
                            stdout=log, stderr=subprocess.STDOUT, env=env)


def _stop(procs):
    stop_processes(procs)


def _diag(probe, name):
    """Latest status values of node `name` from /diagnostics."""
    for msg in reversed(probe.get("/diagnostics")):
        got = status_values(msg, name)
        if got:
            return got
    return None


# chunk rates of a live graph on 2 shared cores: a loaded machine can slow one run; a real
# regression fails every try
@pytest.mark.flaky(reruns=2)
def test_split_graph_and_policy_node(checkpoint, tmp_path):
    common = {"checkpoint": checkpoint, "threads": 1, "diagnostics_period": 0.5,
              "missing_input_timeout": 1.5, "transport": "shm"}
    procs = {
        "geometry_node": _start("geometry_node", common, tmp_path),
        "encoder_node": _start("encoder_node", common | {"instruction": "put the cube in the bowl"}, tmp_path),
        "action_node": _start("action_node", common | {"noise_seed": 7}, tmp_path),
        # policy_node copies its observations out of the ring (shm_views false), the split graph
        # reads in place: equal chunks from both say the two reading paths deliver the same data
        "policy_node": _start("policy_node", common | {"noise_seed": 7, "action_topic": FUSED_TOPIC,
                                                       "shm_views": False,
                                                       "instruction": "put the cube in the bowl"}, tmp_path),
    }
    logs = lambda: "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in tmp_path.glob("*.log"))  # noqa: E731
    probe, obs_pub = Probe("graph_probe"), None
    try:
        probe.listen(tr.TRAJECTORY, SPLIT_TOPIC, tr.qos_reliable(10))
        probe.listen(tr.TRAJECTORY, FUSED_TOPIC, tr.qos_reliable(10))
        probe.listen(tr.DIAGNOSTIC_ARRAY, "/diagnostics", tr.qos_reliable(50))
        obs_pub = LinkPublisher(probe.node, tr.OBSERVATION, OBS_TOPIC, tr.qos_sensor(), mode="shm")
        sent: dict[int, int] = {}
        k = [0]

        def feed(seconds, hz=5.0):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                stamp = 1_000 * S + k[0] * (S // 5)
                obs_pub.publish(fake_observation(stamp, seed=k[0] % 3))
                sent[stamp] = k[0]
                k[0] += 1
                time.sleep(1.0 / hz)

        # warm up until both graphs produce chunks (process start + model load)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and not (probe.get(SPLIT_TOPIC) and probe.get(FUSED_TOPIC)):
            feed(0.5)
        assert probe.get(SPLIT_TOPIC) and probe.get(FUSED_TOPIC), logs()
        assert all(p.poll() is None for p in procs.values()), logs()

        # steady state: 5 Hz for 4 s
        probe.clear()
        t0 = time.monotonic()
        feed(4.0)
        time.sleep(0.5)
        split, fused = probe.timed(SPLIT_TOPIC), probe.timed(FUSED_TOPIC)
        for chunks in (split, fused):
            rate = len(chunks) / (time.monotonic() - t0)
            assert rate > 3.5, (rate, logs())
            for _, c in chunks:
                assert tr.stamp_ns(c.header.stamp) in sent  # every chunk answers one observation
                assert list(c.joint_names) == ["ee_x", "ee_y", "ee_z", "ee_roll", "ee_pitch", "ee_yaw", "gripper"]
                assert [tr.stamp_ns(p.time_from_start) for p in c.points] == [i * S // 5 for i in range(len(c.points))]
        # equal observation + noise seed -> equal chunk from both graphs
        by_stamp = {tr.stamp_ns(c.header.stamp): action_chunk_to_array(c) for _, c in fused}
        common_stamps = [tr.stamp_ns(c.header.stamp) for _, c in split if tr.stamp_ns(c.header.stamp) in by_stamp]
        assert len(common_stamps) >= 10
        for stamp, (_, c) in zip(common_stamps, [x for x in split if tr.stamp_ns(x[1].header.stamp) in by_stamp]):
            np.testing.assert_allclose(action_chunk_to_array(c), by_stamp[stamp], atol=1e-5)
        assert action_chunk_to_array(split[0][1]).shape == (16, 7)
        # no stale drops in steady state, nothing missing
        probe.wait_for(lambda: False, 0.6)
        for name in ("geometry_node", "encoder_node", "action_node", "policy_node"):
            level, msg, values = _diag(probe, name)
            assert values["drops_stale"] == "0" and values["drops_error"] == "0", (name, values)
            assert values["missing_inputs"] == "", (name, msg)
        # every input came through shared memory: read in place where the stage uses it at once
        # (shm_views default), copied where it keeps observations for a later match, and copied
        # by policy_node, told so
        for name, topic, how in (("geometry_node", OBS_TOPIC, "views"), ("encoder_node", "/mix3d/geometry", "views"),
                                 ("action_node", "/mix3d/conditioning", "views"),
                                 ("encoder_node", OBS_TOPIC, "copies"), ("policy_node", OBS_TOPIC, "copies")):
            via = _diag(probe, name)[2][f"transport {topic}"]
            assert re.fullmatch(rf"shm {how} [1-9]\d*, dds 0", via), (name, topic, via)

        # kill geometry_node: split chunks stop, encoder reports the missing input, the rest lives
        os.killpg(procs["geometry_node"].pid, signal.SIGKILL)
        procs["geometry_node"].wait()
        feed(1.0)
        probe.clear()
        feed(2.5)
        assert not probe.get(SPLIT_TOPIC) and len(probe.get(FUSED_TOPIC)) >= 8
        level, msg, values = _diag(probe, "encoder_node")
        assert level == 1 and "/mix3d/geometry" in values["missing_inputs"], msg
        level, msg, values = _diag(probe, "action_node")
        assert "/mix3d/conditioning" in values["missing_inputs"], msg
        assert all(p.poll() is None for n, p in procs.items() if n != "geometry_node"), logs()

        # restart it: chunks flow again
        procs["geometry_node"] = _start("geometry_node", common, tmp_path, name="geometry_node_2")
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not probe.get(SPLIT_TOPIC):
            feed(0.5)
        assert probe.get(SPLIT_TOPIC), logs()
    finally:
        if obs_pub is not None:
            obs_pub.destroy()   # unlinks its ring
        probe.close()
        _stop(list(procs.values()))
