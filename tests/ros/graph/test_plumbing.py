"""Two separate processes pass a mix3d_msgs/Tensor and a sensor_msgs/Image over loopback."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros


def test_tensor_and_image_cross_processes():
    env = os.environ.copy()
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    proc = subprocess.run([sys.executable, "-m", "mix3d_ros.graph.plumbing", "--seed", "3", "--timeout", "30"],
                          capture_output=True, text=True, timeout=90, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    report = json.loads(proc.stdout[: proc.stdout.rindex("}") + 1])
    assert report["listener_pid"] != report["talker_pid"]
    exp, got = report["expected"], report["received"]
    # payload bytes (hash of the raw bytes) and the header stamp survive the trip, field by field
    for kind in ("tensor", "image"):
        assert got[kind]["sha"] == exp[kind]["sha"]
        assert got[kind]["stamp_ns"] == exp[kind]["stamp_ns"] == (1_700_000_003 * 10**9 + 123_456_789)
    assert got["tensor"]["shape"] == [4, 16, 32] and got["tensor"]["dtype"] == "float32"
    assert got["image"]["encoding"] == "rgb8" and got["image"]["shape"] == [48, 64]
