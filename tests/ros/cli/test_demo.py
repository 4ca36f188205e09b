"""The README's main job (`mix3d demo`, what scripts/run_demo.sh runs) end to end on a live graph.

N=1 episode of a tiny random checkpoint: the episode line, a bag that `BagReader` reads with the
episode's task and seed, the episode's MP4 (decoded, one frame per primary image), the replay
command; Ctrl-C mid-run stops every process it started. N=4 episodes of the shipped checkpoint:
whether the main job succeeds at all.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]
pytest.importorskip("sim_bridge.ros.sim_node")

from mix3d_core.data.bag_reader import BagReader  # noqa: E402
from mix3d_core.data.video import read_video  # noqa: E402
from mix3d_core import contract  # noqa: E402
from mix3d_ros.graph.graph_tools import save_tiny_checkpoint  # noqa: E402

CLI = [sys.executable, "-m", "mix3d_core.cli.main", "demo"]


def _env() -> dict[str, str]:
    env = os.environ.copy()
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"]
    env["OMP_NUM_THREADS"] = "1"
    return env


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return save_tiny_checkpoint(str(tmp_path_factory.mktemp("ckpt") / "tiny"), seed=2)


def test_demo_one_episode_leaves_a_readable_bag(ckpt, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([*CLI, "--ckpt", ckpt, "--episodes", "1", "--max-steps", "6", "--out", str(out)],
                          capture_output=True, text=True, timeout=240, env=_env())
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log
    line = re.search(r"episode 1/1\s+(\w+)\s+seed (\d+)\s+(SUCCESS|failure)\s+steps\s+(\d+)\s+latency mean (\d+) ms",
                     proc.stdout)
    assert line, log
    task, seed, steps = line.group(1), int(line.group(2)), int(line.group(4))
    assert (task, seed) == ("spoon_on_towel", 1_000_000) and 1 <= steps <= 6   # task 0, its first seed
    (bag,) = sorted((out / "bags").iterdir())
    assert f"mix3d replay {bag}" in proc.stdout
    with BagReader(bag) as r:
        assert r.complete
        ep = r.episode()
        assert (ep.task, ep.seed, ep.steps) == (task, seed, steps)
        assert ep.success == (line.group(3) == "SUCCESS")
        # the reset observation and one per executed step; chunks stamped with observations
        assert r.topics[contract.JOINT_STATES_TOPIC][1] == steps + 1
        assert r.topics[contract.image_topic("primary")][1] == steps + 1
        assert r.topics[contract.ACTION_TOPIC][1] >= 1
    assert (out / "eval.json").is_file() and (out / "logs" / "sim_node.log").is_file()
    # every node stopped on Ctrl-C: the launcher escalated to neither SIGTERM nor SIGKILL
    assert "processes stopped in" in log and "sending SIGTERM" not in log and "did not stop" not in log, log
    # one MP4 per episode, printed, one frame per recorded primary image
    video = out / "videos" / f"{bag.name}.mp4"
    assert f"video {video}" in proc.stdout
    assert sum(1 for _ in read_video(video)) == steps + 1


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_demo_ctrl_c_stops_every_process(ckpt, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([*CLI, "--ckpt", ckpt, "--episodes", "40", "--max-steps", "6", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=_env())
    lines = []
    try:
        for line in proc.stdout:  # wait until the graph is up and one episode is done
            lines.append(line)
            if line.startswith("episode 1/40"):
                break
        pids = [int(p) for p in re.findall(r"started \w+ \(pid (\d+)\)", "".join(lines))]
        assert len(pids) == 6, "".join(lines)  # recorder, sim, camera, geometry, encoder, action
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, "".join(lines) + rest
    assert time.monotonic() - t0 < 15
    assert "interrupted" in rest
    assert not [p for p in pids if _alive(p)]
    bags = sorted((out / "bags").iterdir())
    assert bags and (bags[0] / "metadata.yaml").is_file()   # finished episodes keep their bags


def test_main_job_with_the_shipped_checkpoint_has_a_success(tmp_path):
    """The README's main job as a user runs it, N = 4 (the first held-out seed of each task, the
    shipped gated checkpoint, the four-node graph): at least one episode ends in success."""
    out = tmp_path / "run"
    proc = subprocess.run([*CLI, "--episodes", "4", "--out", str(out)], capture_output=True, text=True,
                          timeout=900, env=_env())
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log
    done = re.search(r"(\d+)/4 episodes succeeded", proc.stdout)
    assert done, log
    assert len(re.findall(r"^episode \d/4 ", proc.stdout, re.M)) == 4, log
    assert int(done.group(1)) >= 1, proc.stdout


def test_demo_missing_checkpoint_is_a_clear_error(tmp_path):
    proc = subprocess.run([*CLI, "--ckpt", str(tmp_path / "nope")], capture_output=True, text=True,
                          timeout=60, env=_env())
    assert proc.returncode == 2 and "no policy checkpoint" in proc.stderr and "nope" in proc.stderr


def test_run_demo_script_calls_the_demo():
    script = (Path(__file__).resolve().parents[3] / "scripts" / "run_demo.sh").read_text()
    assert script.rstrip().splitlines()[-1] == 'exec mix3d demo "$@"'
