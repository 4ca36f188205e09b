"""camera_node: video files -> observations of the right size and stamps; topic views synced by stamp."""
from __future__ import annotations

import os
import signal
import subprocess
import time

import numpy as np
import pytest

from mix3d_ros import transport as tr
from mix3d_ros.graph.graph_tools import Probe, node_command

pytestmark = pytest.mark.ros
cv2 = pytest.importorskip("cv2")

FPS, N_FRAMES = 10.0, 30


def _write_video(path, shade_of_frame, size=(64, 48)):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, size)
    assert w.isOpened()
    for i in range(N_FRAMES):
        frame = np.zeros((size[1], size[0], 3), np.uint8)
        frame[..., 2] = shade_of_frame(i)  # BGR: red channel carries the frame index
        w.write(frame)
    w.release()


def _stop(proc):
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_video_files_give_observations_with_size_and_stamps(tmp_path):
    a, b = tmp_path / "primary.avi", tmp_path / "wrist.avi"
    _write_video(a, lambda i: 8 * i + 10)
    _write_video(b, lambda i: 250 - 8 * i)
    topic = "/test_cam/observation"
    with Probe("cam_probe") as probe:
        probe.listen(tr.OBSERVATION, topic, tr.qos_sensor())
        cmd = node_command("camera_node", params={
            "source": "opencv", "devices": [str(a), str(b)], "camera_names": ["primary", "wrist"],
            "image_size": 32, "rate": 10.0, "observation_topic": topic,
            "wait_for_subscriber": True})
        proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        try:
            assert probe.wait_for(lambda: len(probe.get(topic)) >= 3, 30)
            time.sleep(3.5)  # let the file run out (30 frames at 10 Hz)
            assert proc.poll() is None, "camera_node must stay up after the video ends"
        finally:
            _stop(proc)
        out = proc.stdout.read()
    msgs = probe.get(topic)
    assert 20 <= len(msgs) <= N_FRAMES, out  # best effort on loopback: (almost) all arrive
    assert "no more frames" in out
    stamps = [tr.stamp_ns(m.header.stamp) for m in msgs]
    shades = []
    for m in msgs:
        imgs, names, _ = tr.observation_arrays(m)
        assert names == ["primary", "wrist"] and imgs.shape == (2, 32, 32, 3)  # [V, H, W, 3]
        assert all(i.header.stamp == m.header.stamp for i in m.images)
        shades.append(int(imgs[0, ..., 0].mean()))  # RGB now: red is channel 0
        assert abs(int(imgs[0, ..., 0].mean()) + int(imgs[1, ..., 0].mean()) - 260) < 6  # same frame index
    idx = [round((s - 10) / 8) for s in shades]  # which file frame each observation shows
    assert idx == sorted(idx) and len(set(idx)) == len(idx)
    # stamps follow the file timeline: frame k is at start + k / fps
    start = stamps[0] - idx[0] * int(1e9 / FPS)
    for k, s in zip(idx, stamps):
        assert abs(s - (start + k * int(1e9 / FPS))) < 2_000_000, (idx, stamps)


def test_topic_views_are_synchronised_by_stamp():
    """In-process camera_node on robot camera topics: pairs within tolerance, skips the rest."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from mix3d_ros.nodes.camera_node import CameraNode

    rclpy.init(args=["x", "--ros-args", "-p", "sync_tolerance:=0.005", "-p", "image_size:=16",
                     "-p", "observation_topic:=/test_sync/obs", "-p", "image_topics:=['/ts/a', '/ts/b']",
                     "-p", "joint_states_topic:=/ts/joint_states",
                     # the joints of this 2-joint test robot (camera_node checks a joint state on arrival)
                     "-p", "joint_names:=['j0', 'j1']", "-p", "joint_lower:=[-1.0, -1.0]",
                     "-p", "joint_upper:=[1.0, 1.0]"])
    try:
        cam = CameraNode()
        src = rclpy.create_node("ts_src")
        ex = SingleThreadedExecutor()
        ex.add_node(cam.node)
        ex.add_node(src)
        got = []
        tr.raw_subscription(src, tr.OBSERVATION, "/test_sync/obs", got.append, tr.qos_sensor())
        pa = tr.RawPublisher(src, tr.IMAGE, "/ts/a", tr.qos_sensor())
        pb = tr.RawPublisher(src, tr.IMAGE, "/ts/b", tr.qos_sensor())
        pj = tr.RawPublisher(src, tr.JOINT_STATE, "/ts/joint_states", tr.qos_sensor())
        for _ in range(40):
            ex.spin_once(timeout_sec=0.05)
        img = np.full((20, 24, 3), 77, np.uint8)
        js = tr.msg_type(tr.JOINT_STATE)(header=tr.header(1), name=["j0", "j1"], position=np.array([0.1, 0.2]),
                                  velocity=np.zeros(0), effort=np.zeros(0))
        pj.publish(js)
        S = 1_000_000_000
        for k, (ta, tb) in enumerate([(1 * S, 1 * S + 2_000_000), (2 * S, 2 * S + 50_000_000), (3 * S, 3 * S)]):
            pa.publish(tr.image_msg(img, ta))
            pb.publish(tr.image_msg(img, tb))
            for _ in range(10):
                ex.spin_once(timeout_sec=0.02)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.02)
        stamps = [tr.stamp_ns(m.header.stamp) for m in got]
        assert stamps == [1 * S, 3 * S]  # the pair 50 ms apart is outside the 5 ms tolerance
        imgs, names, q = tr.observation_arrays(got[0])
        assert names == ["primary", "wrist"] and imgs.shape == (2, 16, 16, 3)
        assert np.array_equal(q, [0.1, 0.2])
        level, _, values = cam.monitor.status()
        assert values["published /test_sync/obs"] == "2"
        src.destroy_node()
        cam.destroy()
    finally:
        rclpy.shutdown()
