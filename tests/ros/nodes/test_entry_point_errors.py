"""A node executable given a corrupt checkpoint exits 2 with one line on stderr (not a traceback,
which only --debug prints); the launcher does not respawn exit 2."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros


def _start(ckpt, *extra):
    return subprocess.run([sys.executable, "-m", "mix3d_ros.nodes.action_node", *extra, "--ros-args",
                           "-p", f"checkpoint:={ckpt}"], capture_output=True, text=True, timeout=180,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})


def test_corrupt_checkpoint_config_exits_2_with_one_line(tmp_path):
    (tmp_path / "config.json").write_text('{"format": "mix3d-policy", ')
    out = _start(tmp_path)
    assert out.returncode == 2, out.stderr[-2000:]
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("[action_node] error: ")]
    assert len(lines) == 1 and "not valid JSON" in lines[0], out.stderr[-2000:]
    assert "Traceback" not in out.stderr
    # printed once: not again as a log record
    assert out.stderr.count(lines[0].removeprefix("[action_node] error: ")) == 1, out.stderr[-2000:]


def test_debug_prints_the_traceback(tmp_path):
    (tmp_path / "config.json").write_text('{"format": "mix3d-policy", ')
    out = _start(tmp_path, "--debug")
    assert out.returncode == 2 and "Traceback" in out.stderr, out.stderr[-2000:]


@pytest.mark.parametrize("exe,params,word", [
    ("sim_node", ["task:=nope"], "unknown task 'nope'"),
    ("sim_node", ["seed:=abc"], "seed"),
    ("recorder_node", ["chunk_size:=5"], "chunk_size"),
    ("recorder_node", ["embodiment:=no_such_robot"], "parameter 'embodiment': embodiment 'no_such_robot'"),
])
def test_robot_side_nodes_refuse_bad_parameters_in_one_line(exe, params, word):
    args = [a for p in params for a in ("-p", p)]
    out = subprocess.run([exe, "--ros-args", *args], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert out.returncode == 2, out.stderr[-2000:]
    assert word in out.stderr and "Traceback" not in out.stderr, out.stderr[-2000:]
