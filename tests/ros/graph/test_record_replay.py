"""Live recording with `mix3d record`, read back with rosbags and mcap_ros2; replay -> re-record; SIGKILL.

Every process runs on loopback in the session's private ROS domain (tests/conftest.py).
"""
from __future__ import annotations

import hashlib
import json
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mix3d_core import contract
from mix3d_core.data.bag_reader import BagReader
from mix3d_core.contract import mix3d_typestore

pytestmark = [pytest.mark.ros, pytest.mark.slow]

PUBLISHER = Path(__file__).with_name("episode_publisher.py")
CLI = [sys.executable, "-m", "mix3d_core.cli.main"]
KEPT = (contract.INSTRUCTION_TOPIC, "/camera/primary/camera_info", "/camera/wrist/camera_info")


def _env() -> dict[str, str]:
    env = os.environ.copy()
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"]
    env["OMP_NUM_THREADS"] = "1"
    return env


def _sha(b) -> str:
    return hashlib.sha256(bytes(b)).hexdigest()


def _recorder(out: Path, *extra: str) -> subprocess.Popen:
    """`mix3d record` as a subprocess, returned once its node is up (it logs 'recording N topics')."""
    proc = subprocess.Popen([*CLI, "record", "--out", str(out), "--flush-interval", "0.2", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env())
    head = []
    for line in proc.stdout:
        head.append(line)
        if " topics into " in line:
            return proc
    proc.wait(timeout=10)
    raise AssertionError("recorder did not start:\n" + "".join(head))


def _stop(proc: subprocess.Popen, sig=signal.SIGINT) -> str:
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0, out
    return out


def _publish(*args: str) -> dict:
    proc = subprocess.run([sys.executable, str(PUBLISHER), *args], capture_output=True, text=True,
                          timeout=90, env=_env())
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _payload_sha(topic: str, raw: bytes, msgtype: str) -> str:
    """What the publisher reports: the pixel bytes for images, the whole (rosbags) CDR otherwise.

    The middleware pads a serialized message to a multiple of 4 bytes, so the recorded CDR can end
    in up to 3 more zero bytes than what was handed to publish(); the message itself is the same.
    """
    ts = mix3d_typestore()
    msg = ts.deserialize_cdr(raw, msgtype)
    return _sha(msg.data) if topic.endswith("image_raw") else _sha(ts.serialize_cdr(msg, msgtype))


def _expected(report: dict, eid: str) -> dict[str, list[str]]:
    exp = {t: list(v) for t, v in report["published"][eid].items()}
    for topic in KEPT:   # published once before the episodes; the recorder puts a copy in every bag
        exp[topic] = report["outside"][topic][-1:] + exp.get(topic, [])
    return exp


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec")
    rec = _recorder(out)
    report = _publish("--episodes", "2", "--steps", "6", "--seed", "0")
    log = _stop(rec)
    return out, report, log


def test_record_live_episodes_read_back(recorded):
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    out, report, log = recorded
    assert sorted(p.name for p in out.iterdir()) == ["ep_0_0", "ep_0_1"], log
    for i, eid in enumerate(["ep_0_0", "ep_0_1"]):
        bag, exp = out / eid, _expected(report, eid)
        assert (bag / "metadata.yaml").is_file()
        # rosbags' AnyReader
        with AnyReader([bag], default_typestore=mix3d_typestore()) as r:
            assert {t: info.msgcount for t, info in r.topics.items()} == {t: len(v) for t, v in exp.items()}
            got: dict[str, list[str]] = {}
            for conn, _, raw in r.messages():
                got.setdefault(conn.topic, []).append(_payload_sha(conn.topic, raw, conn.msgtype))
            assert got == exp
        # mcap_ros2's reader decodes with the message definitions stored in the file
        got2: dict[str, list[str]] = {}
        for m in read_ros2_messages(str(bag / f"{eid}_0.mcap")):
            if m.channel.topic.endswith("image_raw"):
                assert (m.ros_msg.height, m.ros_msg.width, m.ros_msg.encoding) == (32, 40, "rgb8")
                got2.setdefault(m.channel.topic, []).append(_sha(m.ros_msg.data))
            else:
                got2.setdefault(m.channel.topic, []).append(m.channel.topic)
        assert {t: len(v) for t, v in got2.items()} == {t: len(v) for t, v in exp.items()}
        for cam in ("primary", "wrist"):
            assert got2[contract.image_topic(cam)] == exp[contract.image_topic(cam)]
        # episode metadata from the events, and the QoS the publishers offered
        with BagReader(bag) as r:
            ep = r.episode()
            assert (ep.episode_id, ep.task, ep.seed, ep.success, ep.steps) == (eid, "pick_red", 100 + i, i == 0, 6)
            assert r.custom_data["mix3d.task"] == "pick_red" and r.custom_data["mix3d.seed"] == str(100 + i)
            assert r.custom_data["mix3d.success"] == ("true" if i == 0 else "false")
        from rosbags.interfaces import QosDurability, QosReliability

        from mix3d_ros.graph.replay import bag_qos
        with BagReader(bag) as r:
            qos = bag_qos(r)
        # the test publisher offers reliable images (the boundary default would be best effort)
        assert qos[contract.image_topic("primary")][0].reliability == QosReliability.RELIABLE
        assert qos[contract.INSTRUCTION_TOPIC][0].durability == QosDurability.TRANSIENT_LOCAL


def _sequence(bag: Path) -> list[tuple[str, bytes, int]]:
    with BagReader(bag) as r:
        return [(m.topic, m.data, m.log_time) for m in r.messages()]


def test_replay_rerecord_same_messages_order_and_timing(recorded, tmp_path):
    out, _, _ = recorded
    src = out / "ep_0_0"
    rec = _recorder(tmp_path)
    play = subprocess.run([*CLI, "replay", str(src), "--wait-for-subscribers", "30"],
                          capture_output=True, text=True, timeout=90, env=_env())
    log = _stop(rec)
    assert play.returncode == 0, play.stdout + play.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["ep_0_0"], log
    orig, again = _sequence(src), _sequence(tmp_path / "ep_0_0")
    by_topic = lambda seq: {t: [d for tt, d, _ in seq if tt == t] for t in {x[0] for x in seq}}  # noqa: E731
    assert by_topic(again) == by_topic(orig)      # same bytes, same per-topic order
    tol = 0.06e9
    key = {(t, d): i for i, (t, d, _) in enumerate(orig)}
    t0o, t0a = orig[0][2], again[0][2]
    for (t, d, ta) in again:
        assert abs((ta - t0a) - (orig[key[(t, d)]][2] - t0o)) < tol, (t, (ta - t0a) / 1e9)
    # global order: only messages recorded within the tolerance of each other may swap
    idx = [key[(t, d)] for t, d, _ in again]
    for a, b in zip(idx, idx[1:]):
        assert b > a or orig[a][2] - orig[b][2] < tol


def test_replay_rate_offset_topics_remap_clock(recorded, tmp_path):
    out, _, _ = recorded
    src = out / "ep_0_1"
    orig = [(d, t) for topic, d, t in _sequence(src) if topic == contract.JOINT_STATES_TOPIC]
    bag_start = _sequence(src)[0][2]
    offset = (orig[2][1] - bag_start) / 1e9 - 0.01      # skip the first two joint states
    rec = _recorder(tmp_path, "--no-split", "--topics", "/robot2/joint_states")
    play = subprocess.run([*CLI, "replay", str(src), "--topics", contract.JOINT_STATES_TOPIC, "--remap",
                           "/joint_states:=/robot2/joint_states", "--rate", "2", "--start-offset", str(offset),
                           "--clock-hz", "40", "--wait-for-subscribers", "30"],
                          capture_output=True, text=True, timeout=90, env=_env())
    log = _stop(rec)
    assert play.returncode == 0, play.stdout + play.stderr
    assert json.loads(play.stdout.strip().splitlines()[-1])["published"] == {contract.JOINT_STATES_TOPIC: 4}
    (bag,) = list(tmp_path.iterdir())
    seq = _sequence(bag)
    got = [(d, t) for topic, d, t in seq if topic == "/robot2/joint_states"]
    assert [d for d, _ in got] == [d for d, _ in orig[2:]], log
    # --rate 2 halves the gaps: each message is received on the bag's schedule compressed 2x. The
    # times are the recorder's receive times, so one message the scheduler delays on a loaded
    # machine shifts itself (and so the two gaps around it), not the schedule: measure every
    # message's lateness against the earliest-anchored 2x schedule and require the median on time.
    anchor = min(t - o / 2 for (_, t), (_, o) in zip(got, orig[2:]))
    late = sorted(t - o / 2 - anchor for (_, t), (_, o) in zip(got, orig[2:]))
    # At --rate 1 the same measure is the median of (o_i - o_0) / 2 (about 3/4 of a gap): the bound
    # is half of that, midway between the two rates.
    at_rate_1 = statistics.median((o - orig[2][1]) / 2 for _, o in orig[2:])
    assert statistics.median(late) < at_rate_1 / 2, (late, at_rate_1)
    ts = mix3d_typestore()
    clock = [contract.stamp_ns(ts.deserialize_cdr(d, contract.CLOCK).clock) for topic, d, _ in seq if topic == contract.CLOCK_TOPIC]
    assert len(clock) >= 3 and clock == sorted(clock)           # synthesized bag-time /clock
    assert bag_start + offset * 1e9 - 1e6 <= clock[0] and clock[-1] <= orig[-1][1] + 0.1e9


def test_replay_bad_input_names_the_problem(recorded, tmp_path):
    out, _, _ = recorded
    bad = subprocess.run([*CLI, "replay", str(tmp_path / "nope")], capture_output=True, text=True,
                         timeout=60, env=_env())
    assert bad.returncode == 2 and "nope" in bad.stderr
    bad = subprocess.run([*CLI, "replay", str(out / "ep_0_0"), "--topics", "/not/there"],
                         capture_output=True, text=True, timeout=60, env=_env())
    assert bad.returncode == 2 and "/not/there" in bad.stderr


def test_sigkill_mid_episode_leaves_readable_bag(tmp_path):
    rec = _recorder(tmp_path, "--reorder-window", "0.1")
    pub = subprocess.Popen([sys.executable, str(PUBLISHER), "--episodes", "1", "--steps", "60", "--no-end",
                            "--seed", "5"], stdout=subprocess.PIPE, text=True, env=_env())
    kill_step = None
    try:
        for line in pub.stdout:
            msg = json.loads(line)
            if msg.get("step") == 30:
                rec.send_signal(signal.SIGKILL)
                kill_step = 30
                break
        rest, _ = pub.communicate(timeout=60)
    finally:
        for p in (pub, rec):
            if p.poll() is None:
                p.kill()
    rec.wait(timeout=10)
    assert kill_step is not None and rec.returncode == -signal.SIGKILL
    report = json.loads(rest.strip().splitlines()[-1])
    (bag,) = list(tmp_path.iterdir())
    assert not (bag / "metadata.yaml").exists()
    with BagReader(bag) as r:
        assert not r.complete
        got: dict[str, list[str]] = {}
        for m in r.messages():
            got.setdefault(m.topic, []).append(_payload_sha(m.topic, m.data, m.msgtype))
        assert r.episode().episode_id == "ep_5_0" and r.episode().success is None
    exp = _expected(report, "ep_5_0")
    n = len(got[contract.image_topic("primary")])
    # what was flushed is a prefix of what was published; at most ~0.2 s flush + 0.1 s reorder
    # window + timer/scheduling slack (20 Hz steps) are lost
    assert 30 - 14 <= n <= 31, n
    for topic, shas in got.items():
        assert shas == exp[topic][: len(shas)], topic


def test_sigterm_mid_episode_closes_the_open_bag(tmp_path):
    rec = _recorder(tmp_path)
    pub = subprocess.Popen([sys.executable, str(PUBLISHER), "--episodes", "1", "--steps", "40", "--no-end",
                            "--seed", "6"], stdout=subprocess.PIPE, text=True, env=_env())
    try:
        for line in pub.stdout:
            if json.loads(line).get("step") == 10:
                break
        log = _stop(rec, signal.SIGTERM)
    finally:
        for p in (pub, rec):
            if p.poll() is None:
                p.kill()
        pub.communicate(timeout=30)
    (bag,) = list(tmp_path.iterdir())
    assert (bag / "metadata.yaml").is_file(), log
    with BagReader(bag) as r:
        assert r.complete                                   # summary + metadata written on SIGTERM
        assert r.topics[contract.image_topic("wrist")][1] >= 10
        ep = r.episode()
        assert ep.episode_id == "ep_6_0" and ep.success is None and r.custom_data["mix3d.seed"] == "100"


def test_record_sim_node_episode(tmp_path):
    """The real sim_node (best-effort sensors) -> `mix3d record`: both readers agree and the episode
    metadata comes from its events.  The sim starts stepping at once, so the first observations
    may go by before the recorder has discovered it; the START event is durable and still opens
    the bag."""
    pytest.importorskip("sim_bridge.ros.sim_node")
    from mcap_ros2.reader import read_ros2_messages
    from rosbags.highlevel import AnyReader

    rec = _recorder(tmp_path)
    sim = subprocess.Popen([sys.executable, "-m", "sim_bridge.ros.sim_node", "--ros-args", "-p", "max_steps:=20",
                            "-p", "image_size:=48", "-p", "real_time_factor:=1.0"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env())
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and not list(tmp_path.glob("*/metadata.yaml")):
            assert sim.poll() is None, sim.communicate()[0]
            time.sleep(0.2)
    finally:
        sim.send_signal(signal.SIGINT)
        sim_log = sim.communicate(timeout=30)[0]
    log = _stop(rec)
    (bag,) = list(tmp_path.iterdir())
    assert (bag / "metadata.yaml").is_file(), log + sim_log
    with AnyReader([bag], default_typestore=mix3d_typestore()) as r:
        counts = {t: info.msgcount for t, info in r.topics.items()}
        shas = {c: [_payload_sha(conn.topic, raw, conn.msgtype) for conn, _, raw in
                    r.messages(connections=[x for x in r.connections if x.topic == contract.image_topic(c)])]
                for c in ("primary", "wrist")}
    counts2: dict[str, int] = {}
    shas2: dict[str, list[str]] = {"primary": [], "wrist": []}
    for m in read_ros2_messages(str(bag / f"{bag.name}_0.mcap")):
        counts2[m.channel.topic] = counts2.get(m.channel.topic, 0) + 1
        if m.channel.topic.endswith("image_raw"):
            assert (m.ros_msg.height, m.ros_msg.width) == (48, 48)
            shas2[m.channel.topic.split("/")[2]].append(_sha(m.ros_msg.data))
    assert counts == counts2, (counts, counts2)
    assert shas == shas2, (shas, shas2, log, sim_log)
    assert counts[contract.EPISODE_TOPIC] == 2 and counts[contract.INSTRUCTION_TOPIC] >= 1
    # 21 published over 4 s; DDS discovery on a loaded 2-core machine can take ~2 s of them
    assert counts[contract.image_topic("primary")] >= 5
    with BagReader(bag) as r:
        ep = r.episode()
    assert ep.task == "carrot_on_plate" and ep.steps == 20 and ep.success is not None


def test_qos_adapts_when_a_best_effort_publisher_joins(tmp_path):
    import rclpy
    from rclpy.qos import QoSProfile, QoSReliabilityPolicy

    from mix3d_ros.transport import rclpy_type

    rec = _recorder(tmp_path, "--no-split", "--reorder-window", "0.1")
    ts = mix3d_typestore()
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("qos_probe", context=ctx)

    def js(tag: str, i: int) -> bytes:
        return bytes(ts.serialize_cdr(contract.joint_state_msg([tag], [float(i)], [0.0], i), contract.JOINT_STATE))

    def wait_matched(pub) -> None:
        deadline = time.monotonic() + 30
        while not pub.get_subscription_count():
            assert time.monotonic() < deadline, "recorder never subscribed"
            time.sleep(0.05)
        time.sleep(0.3)

    try:
        cls = rclpy_type(contract.JOINT_STATE)
        a = node.create_publisher(cls, contract.JOINT_STATES_TOPIC, QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE))
        wait_matched(a)
        for i in range(5):
            a.publish(js("A", i))
            time.sleep(0.02)
        b = node.create_publisher(cls, contract.JOINT_STATES_TOPIC,
                                  QoSProfile(depth=10, reliability=QoSReliabilityPolicy.BEST_EFFORT))
        wait_matched(b)   # a reliable subscription never matches b: the recorder re-subscribed
        for i in range(5):
            b.publish(js("B", i))
            time.sleep(0.05)
        time.sleep(0.5)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    log = _stop(rec)
    assert "re-subscribing as best_effort" in log, log
    (bag,) = list(tmp_path.iterdir())
    with BagReader(bag) as r:
        tags = [(r.decode(m).name[0], int(r.decode(m).position[0])) for m in r.messages([contract.JOINT_STATES_TOPIC])]
    assert [t for t in tags if t[0] == "A"] == [("A", i) for i in range(5)]
    assert len([t for t in tags if t[0] == "B"]) >= 4, tags     # best effort on loopback
