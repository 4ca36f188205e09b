"""The nodes read the robot from the embodiment, not from WidowX constants: a 6-joint arm with
joint-position actions runs policy_node end to end; a policy is never run on a robot it was not
trained for (refused at start, or as soon as the robot announces itself); the sim announces the
WidowX it is."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from mix3d_core import contract
from mix3d_ros import transport as tr
from mix3d_ros.graph.graph_tools import Probe, node_command, save_tiny_checkpoint, wait_until

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))
from embodiment_kit import SO101_JOINTS, SO101_LIKE  # noqa: E402 - tests/embodiment_kit.py
from test_fault_inputs import S, Harness, _pair  # noqa: E402

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def so101_ckpt(tmp_path_factory):
    return save_tiny_checkpoint(str(tmp_path_factory.mktemp("so101") / "ckpt"), seed=3, embodiment=SO101_LIKE,
                                camera_names=SO101_LIKE.camera_names, image_size=56)


@pytest.fixture(scope="module")
def widowx_ckpt(tmp_path_factory):
    return save_tiny_checkpoint(str(tmp_path_factory.mktemp("wx") / "ckpt"), seed=4, image_size=56)


@pytest.mark.slow
def test_a_six_joint_arm_with_joint_position_actions_runs_policy_node(so101_ckpt):
    """policy_node on an SO-101-like checkpoint: it subscribes to that robot's cameras, builds the
    6-D state from its joint names (listed in another order, with an extra joint) and publishes
    6-D chunks named as its joints, the gripper joint not clamped to [0, 1] like a WidowX gripper."""
    from mix3d_ros.nodes.policy_node import PolicyNode

    h = Harness({"checkpoint": so101_ckpt, "threads": 1, "noise_seed": 1, "action_topic": "/so/chunk",
                 "input": "topics", "image_topics": "['/so/front', '/so/wrist']", "joint_states_topic": "/so/js",
                 "sync_tolerance": 0.005, "instruction": "'pick up the cube'", "log_throttle": 0.0})
    try:
        h.listen(tr.TRAJECTORY, "/so/chunk", tr.qos_reliable(10))
        pubs = [tr.RawPublisher(h.src, tr.IMAGE, t, tr.qos_sensor()) for t in ("/so/front", "/so/wrist")]
        js = tr.RawPublisher(h.src, tr.JOINT_STATE, "/so/js", tr.qos_sensor())
        h.add(PolicyNode())
        assert h.stage.p["camera_names"] == ["front", "wrist"]  # the checkpoint's, not primary/wrist
        wait_until(lambda: js.get_subscription_count() and all(p.get_subscription_count() for p in pubs),
                   what="policy_node subscriptions")
        names = ["tool_led", *reversed(SO101_JOINTS)]  # an extra joint, and another order
        q = np.r_[0.0, np.linspace(0.1, 0.6, 6)]  # inside every joint's limits (the gripper from -0.17)
        js.publish(tr.msg_type(tr.JOINT_STATE)(header=tr.header(1), name=names, position=q, velocity=np.zeros(0),
                                               effort=np.zeros(0)))
        time.sleep(0.3)
        _pair(pubs, 5 * S, img=np.full((48, 64, 3), 90, np.uint8))
        wait_until(lambda: h.n("/so/chunk") >= 1, what="a chunk for the SO-101-like arm")
        chunk = h.got["/so/chunk"][0]
        assert list(chunk.joint_names) == list(SO101_JOINTS)
        actions = np.array([p.positions for p in chunk.points])  # [T, 6]
        assert actions.shape[1] == 6 and np.all(np.isfinite(actions))
        drops = {k: v for k, v in h.stage.monitor.drops.items() if v}
        assert drops == {}, drops
    finally:
        h.close()


def _run_policy_node(ckpt, *params, timeout=120):
    args = [a for p in params for a in ("-p", p)]
    return subprocess.run([sys.executable, "-m", "mix3d_ros.nodes.policy_node", "--ros-args", "-p", f"checkpoint:={ckpt}",
                           "-p", "threads:=1", *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})


def _one_error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.startswith("[policy_node] error: ")]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr[-3000:]
    return lines[0]


@pytest.mark.slow
def test_a_robot_of_another_embodiment_is_refused_at_start_in_one_line(widowx_ckpt, tmp_path):
    spec = tmp_path / "so101.json"
    spec.write_text(SO101_LIKE.to_json())
    out = _run_policy_node(widowx_ckpt, f"embodiment:={spec}")
    assert out.returncode == 2, out.stderr[-3000:]
    line = _one_error_line(out.stderr)
    assert "widowx_250s_sim" in line and "so101_like" in line, line
    # and cameras it was not trained on
    out = _run_policy_node(widowx_ckpt, "camera_names:=['front', 'wrist']")
    assert out.returncode == 2 and "camera_names" in _one_error_line(out.stderr)


@pytest.mark.slow
def test_policy_node_stops_when_the_robot_announces_another_embodiment(widowx_ckpt, tmp_path):
    """A driver of another robot on the latched /mix3d/embodiment: the node exits 2 with one line
    naming both robots, instead of waiting to command it."""
    with Probe("announcer") as probe:
        pub = probe.publisher(tr.STRING, contract.EMBODIMENT_TOPIC, tr.qos_reliable(1, latched=True))
        pub.publish(tr.msg_type(tr.STRING)(data=SO101_LIKE.to_json()))
        out = _run_policy_node(widowx_ckpt)
    assert out.returncode == 2, out.stderr[-3000:]
    line = _one_error_line(out.stderr)
    assert "widowx_250s_sim" in line and "so101_like" in line and contract.EMBODIMENT_TOPIC in line, line


@pytest.mark.slow
def test_sim_node_announces_the_widowx_it_is(tmp_path):
    proc = subprocess.Popen(node_command("sim_node", None, {"image_size": 64, "max_steps": 1000}, str(tmp_path)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        with Probe("embodiment_probe") as probe:
            probe.listen(tr.STRING, contract.EMBODIMENT_TOPIC, tr.qos_reliable(1, latched=True))
            assert probe.wait_for(lambda: probe.get(contract.EMBODIMENT_TOPIC), 60)
            got = contract.Embodiment.from_json(probe.get(contract.EMBODIMENT_TOPIC)[0].data)
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    contract.check_compatible(contract.WIDOWX, got, "the sim")  # raises on any difference that matters
    assert {(c.width, c.height) for c in got.cameras} == {(64, 64)}
    assert json.loads(got.to_json())["name"] == "widowx_250s_sim"
