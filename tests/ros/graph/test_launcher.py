"""`mix3d up <profile>`: profiles parse, the processes start with their parameters, Ctrl-C stops
every child within 5 s, and killing the launcher leaves no orphans."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from importlib.metadata import entry_points
from pathlib import Path

import pytest
import yaml

from mix3d_ros.graph.graph_tools import child_pids
from mix3d_ros.graph.launcher import list_profiles, load_profile

pytestmark = pytest.mark.ros


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.fixture
def ckpt(tmp_path):
    """A checkpoint directory as far as a profile reads one: config.json's image_size."""
    (tmp_path / "ckpt").mkdir()
    (tmp_path / "ckpt" / "config.json").write_text('{"image_size": 112}')
    return str(tmp_path / "ckpt")


def test_profiles_and_overrides(ckpt):
    assert {"sim_split", "sim_policy"} <= set(list_profiles())
    assert any(ep.name == "up" for ep in entry_points(group="mix3d.verbs"))
    prof = load_profile("sim_split", checkpoint=ckpt, overrides=["sim_node.task=stack_blocks", "action_node.noise_seed=3"])
    assert [p.executable for p in prof.processes] == ["sim_node", "camera_node", "geometry_node", "encoder_node",
                                                      "action_node"]
    by = {p.name: p.params for p in prof.processes}
    assert by["geometry_node"]["checkpoint"] == by["action_node"]["checkpoint"] == ckpt
    assert by["camera_node"]["image_size"] == 112  # 'auto': the checkpoint's view size
    assert by["sim_node"]["task"] == "stack_blocks" and by["action_node"]["noise_seed"] == 3
    assert "checkpoint" not in by["camera_node"]
    with pytest.raises(ValueError, match="node.param=value"):
        load_profile("sim_split", overrides=["oops"])
    with pytest.raises(FileNotFoundError, match="no profile 'nope'"):
        load_profile("nope")


def _up(args, **kw):
    return subprocess.Popen([sys.executable, "-m", "mix3d_ros.cli.up", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True, **kw)


def _light_profile(tmp_path):
    path = tmp_path / "two_cams.yaml"
    path.write_text(yaml.safe_dump({
        "description": "two camera nodes",
        "processes": [{"package": "mix3d_ros", "executable": "camera_node", "name": "cam_a"},
                      {"package": "mix3d_ros", "executable": "camera_node", "name": "cam_b"}],
        "parameters": {"cam_a": {"observation_topic": "/up_test/a"},
                       "cam_b": {"observation_topic": "/up_test/b", "image_size": 64}}}))
    return str(path)


def _wait_children(pid, n, timeout=30):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        kids = child_pids(pid)
        if len(kids) >= n:
            return kids
        time.sleep(0.1)
    raise AssertionError(f"launcher started {child_pids(pid)} (wanted {n} processes)")


def test_ctrl_c_stops_everything_within_5s(tmp_path):
    up = _up([_light_profile(tmp_path)])
    try:
        kids = _wait_children(up.pid, 2)
        time.sleep(4.0)  # nodes fully up (rclpy imported, spinning)
        assert all(_alive(k) for k in kids)
        t0 = time.monotonic()
        os.killpg(up.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        up.wait(timeout=10)
        elapsed = time.monotonic() - t0
        assert elapsed < 5.0 and not any(_alive(k) for k in kids), up.stdout.read()
        assert up.returncode == 0
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)


def test_killed_launcher_leaves_no_orphans(tmp_path):
    up = _up([_light_profile(tmp_path)])
    kids = _wait_children(up.pid, 2)
    time.sleep(2.0)
    up.kill()  # SIGKILL: the launcher cannot clean up; the parent-death signal must
    up.wait()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.1)
    leftover = [k for k in kids if _alive(k)]
    for k in leftover:
        os.kill(k, signal.SIGKILL)
    assert not leftover, "children outlived a killed launcher"


@pytest.mark.slow
def test_up_sim_policy_drives_the_sim(tmp_path):
    from mix3d_ros import transport as tr
    from mix3d_ros.graph.graph_tools import Probe, launcher_children, save_tiny_checkpoint

    pytest.importorskip("sim_bridge.ros.sim_node")
    ckpt = save_tiny_checkpoint(str(tmp_path / "ckpt"), seed=2)
    up = _up(["sim_policy", "--checkpoint", ckpt, "--set", "sim_node.image_size=112",
              "--set", "sim_node.max_steps=100000", "--log-dir", str(tmp_path)],
             env=os.environ | {"OMP_NUM_THREADS": "1"})
    try:
        with Probe("up_probe") as probe:
            probe.listen(tr.TRAJECTORY, "/mix3d/action_chunk", tr.qos_reliable(10))
            ok = probe.wait_for(lambda: len(probe.get("/mix3d/action_chunk")) >= 3, 120)
        logs = "\n".join(p.read_text()[-2000:] for p in tmp_path.glob("*.log"))
        assert ok, logs
        kids = child_pids(up.pid)  # the three nodes, and the warm standby once it is due
        assert len(launcher_children(up.pid)) == 3 and len(kids) in (3, 4)
        t0 = time.monotonic()
        os.killpg(up.pid, signal.SIGINT)
        up.wait(timeout=10)
        assert time.monotonic() - t0 < 5.0 and not any(_alive(k) for k in kids)
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)


def test_launch_files_start_the_profile_processes(monkeypatch, ckpt):
    """Without the ROS launch packages installed here, stub them and check what the files build."""
    import importlib.util
    import types

    class Rec:
        def __init__(self, *a, **kw):
            self.args, self.kw = a, kw

    class Config(Rec):
        def perform(self, context):
            return ckpt

    stubs = {"launch": types.ModuleType("launch"), "launch.actions": types.ModuleType("launch.actions"),
             "launch.substitutions": types.ModuleType("launch.substitutions"),
             "launch_ros": types.ModuleType("launch_ros"), "launch_ros.actions": types.ModuleType("launch_ros.actions")}
    stubs["launch"].LaunchDescription = Rec
    stubs["launch.actions"].DeclareLaunchArgument = stubs["launch.actions"].OpaqueFunction = Rec
    stubs["launch.substitutions"].LaunchConfiguration = Config
    stubs["launch_ros.actions"].Node = Rec
    for name, mod in stubs.items():
        monkeypatch.setitem(sys.modules, name, mod)
    root = Path(__file__).resolve().parents[3] / "mix3d_ros" / "launch"
    for prof in ("sim_split", "sim_policy"):
        spec = importlib.util.spec_from_file_location(prof, root / f"{prof}.launch.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        ld = mod.generate_launch_description()
        opaque = ld.args[0][1]
        nodes = opaque.kw["function"](None)
        expected = load_profile(prof, checkpoint=ckpt).processes
        assert [(n.kw["package"], n.kw["executable"]) for n in nodes] == [(p.package, p.executable) for p in expected]
        assert [n.kw["parameters"] for n in nodes] == [[p.params] for p in expected]


def test_cpu_budget_shares_the_cores_among_torch_stages(ckpt):
    """On 2 cores each split stage gets 1 thread, not torch's default 2."""
    from mix3d_ros.graph.cpu_budget import thread_budget

    two = load_profile("sim_split", checkpoint=ckpt, cores=2)
    assert two.budget == {"geometry_node": 1, "encoder_node": 1, "action_node": 1}
    by = {p.name: p for p in two.processes}
    assert by["action_node"].params["threads"] == 1 and by["action_node"].env["OMP_NUM_THREADS"] == "1"
    assert "threads" not in by["sim_node"].params and "2 cores" in two.budget_line()
    assert load_profile("sim_split", cores=16).budget["encoder_node"] == 5  # (16 - 1 robot side) // 3
    assert load_profile("sim_policy", cores=8).budget == {"policy_node": 7}
    # an explicit setting wins and counts against the rest
    prof = load_profile("sim_split", cores=8, overrides=["encoder_node.threads=4"])
    assert prof.budget == {"geometry_node": 1, "encoder_node": 4, "action_node": 1}
    assert thread_budget([("a", "policy_node", {})], cores=1) == {"a": 1}


def test_a_dead_child_is_respawned_with_back_off(tmp_path):
    """`mix3d up` restarts a node that died (killed), after the profile's first delay."""
    path = tmp_path / "respawn.yaml"
    path.write_text(yaml.safe_dump({
        "description": "one camera node",
        "respawn": {"delay_s": 0.2, "max_delay_s": 1.0},
        "processes": [{"package": "mix3d_ros", "executable": "camera_node", "name": "cam_a"}],
        "parameters": {"cam_a": {"observation_topic": "/up_test/r"}}}))
    up = _up([str(path)])
    try:
        kids = _wait_children(up.pid, 1)
        time.sleep(3.0)
        os.kill(kids[0], signal.SIGKILL)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not [k for k in child_pids(up.pid) if k != kids[0] and _alive(k)]:
            time.sleep(0.1)
        again = [k for k in child_pids(up.pid) if k != kids[0] and _alive(k)]
        assert again, "the killed node was not respawned"
        time.sleep(1.0)
        os.killpg(up.pid, signal.SIGINT)
        out, _ = up.communicate(timeout=15)
        assert "cam_a exited with code -9" in out and "respawning in 0.2 s" in out, out
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)


def test_a_configuration_error_stops_the_whole_launch_with_exit_2(tmp_path):
    """A child that exits 2 (duplicate camera names: fails the same on every start) is not
    respawned and does not leave the rest running: the launcher stops every process and exits 2,
    repeating the child's one error line."""
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({
        "description": "one good camera node, one with a bad parameter",
        "processes": [{"package": "mix3d_ros", "executable": "camera_node", "name": "cam_a"},
                      {"package": "mix3d_ros", "executable": "camera_node", "name": "cam_bad"}],
        "parameters": {"cam_a": {"observation_topic": "/up_test/c"},
                       "cam_bad": {"camera_names": ["a", "a"]}}}))
    up = _up([str(path), "--log-dir", str(tmp_path)])
    try:
        kids = _wait_children(up.pid, 2)
        out, _ = up.communicate(timeout=60)
        assert up.returncode == 2, out
        assert "cam_bad exited with a configuration error" in out and "camera_names" in out, out
        assert not any(_alive(k) for k in kids), "the good node outlived the stopped launch"
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)


def test_a_stage_whose_heartbeat_stops_is_killed_and_respawned(tmp_path):
    """Alive is not enough: a node whose executor stops (here SIGSTOP: the pid stays, nothing runs)
    stops beating its heartbeat file; after hang_timeout_s the launcher kills and respawns it."""
    path = tmp_path / "hang.yaml"
    path.write_text(yaml.safe_dump({
        "description": "one camera node that will hang",
        "respawn": {"delay_s": 0.2, "hang_timeout_s": 2.0},
        "processes": [{"package": "mix3d_ros", "executable": "camera_node", "name": "cam_h"}],
        "parameters": {"cam_h": {"observation_topic": "/up_test/h", "diagnostics_period": 0.2}}}))
    up = _up([str(path)])
    try:
        first = _wait_children(up.pid, 1)[0]
        time.sleep(4.0)  # up and beating; a healthy node is never judged hung
        assert _alive(first) and child_pids(up.pid) == [first]
        os.kill(first, signal.SIGSTOP)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not [k for k in child_pids(up.pid) if k != first and _alive(k)]:
            time.sleep(0.1)
        assert [k for k in child_pids(up.pid) if k != first and _alive(k)], "the hung node was not replaced"
        assert not _alive(first)
        os.killpg(up.pid, signal.SIGINT)
        out, _ = up.communicate(timeout=15)
        assert "cam_h (pid %d) is alive but sent no heartbeat" % first in out, out
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)


def test_dry_run_prints_inline_parameters_and_leaves_no_files(tmp_path):
    before = {p.name for p in Path(tempfile.gettempdir()).iterdir() if p.name.startswith(("mix3d_up_", "sim_node_"))}
    out = subprocess.run([sys.executable, "-m", "mix3d_ros.cli.up", "sim_split", "--dry-run"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    after = {p.name for p in Path(tempfile.gettempdir()).iterdir() if p.name.startswith(("mix3d_up_", "sim_node_"))}
    assert after == before, f"left behind: {after - before}"
    assert "-p seed:=0" in out.stdout and "--params-file" not in out.stdout, out.stdout


def test_profiles_default_to_the_shipped_checkpoint_and_its_view_size():
    """`mix3d up sim_split` as typed: every torch stage gets the shipped checkpoint and camera_node
    resizes to the size that checkpoint was trained at (224 px), not a fixed 112."""
    import json

    from mix3d_ros.graph.profiles import default_checkpoint

    shipped = default_checkpoint().resolve()
    size = json.loads((shipped / "config.json").read_text())["image_size"]
    for name in ("sim_split", "sim_policy"):
        by = {p.name: p.params for p in load_profile(name).processes}
        ckpts = {v["checkpoint"] for v in by.values() if "checkpoint" in v}
        assert ckpts == {str(shipped)}, (name, ckpts)
        assert by["camera_node"]["image_size"] == size == 224
    # an explicit checkpoint still wins, and the view size follows it
    other = load_profile("sim_policy", checkpoint=str(shipped))
    assert {p.name: p.params for p in other.processes}["policy_node"]["checkpoint"] == str(shipped)


@pytest.mark.slow
def test_a_killed_torch_stage_is_respawned_in_the_warm_standby(tmp_path):
    """Respawn within 10 s: a spare that imported torch and transformers in advance
    becomes the killed geometry_node (same pid as the spare, the node's own command line and log,
    model loaded without importing torch again); a new spare follows; Ctrl-C leaves nothing."""
    import re

    from mix3d_ros.graph.graph_tools import launcher_children, save_tiny_checkpoint

    ckpt = save_tiny_checkpoint(str(tmp_path / "ckpt"), seed=1)
    path = tmp_path / "warm.yaml"
    path.write_text(yaml.safe_dump({
        "description": "one geometry stage",
        "respawn": {"delay_s": 0.2, "standby_delay_s": 0.5},
        "processes": [{"package": "mix3d_ros", "executable": "geometry_node"}],
        "parameters": {"geometry_node": {"checkpoint": ckpt, "observation_topic": "/warm_test/obs",
                                         "geometry_topic": "/warm_test/geo"}}}))
    logs = tmp_path / "logs"
    logs.mkdir()
    up = _up([str(path), "--log-dir", str(logs)], env=os.environ | {"OMP_NUM_THREADS": "1"})
    node_log, spare_log = logs / "geometry_node.log", logs / "standby.log"

    def wait_for(pred, what, timeout=180):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return
            time.sleep(0.1)
        raise AssertionError(f"timed out waiting for {what}\n" + "\n".join(
            f"--- {p.name}\n{p.read_text()[-3000:]}" for p in logs.glob("*.log")))

    def ready_pids():
        return [int(m) for m in re.findall(r"warm standby \(pid (\d+)\) ready",
                                           spare_log.read_text() if spare_log.exists() else "")]

    try:
        wait_for(lambda: "loaded geometry stage" in (node_log.read_text() if node_log.exists() else ""),
                 "the first geometry_node")
        wait_for(lambda: ready_pids(), "the warm standby")
        spare = ready_pids()[0]
        first = launcher_children(up.pid)["geometry_node"]
        assert first != spare
        os.kill(first, signal.SIGKILL)
        wait_for(lambda: launcher_children(up.pid).get("geometry_node") not in (None, first), "the respawn")
        assert launcher_children(up.pid)["geometry_node"] == spare  # the spare became the node
        cmdline = Path(f"/proc/{spare}/cmdline").read_text()
        assert "__node:=geometry_node" in cmdline and "standby" not in cmdline
        wait_for(lambda: node_log.read_text().count("loaded geometry stage") == 2, "the model load in the spare")
        second = node_log.read_text().split("loaded geometry stage")[-1].split("\n")[0]
        torch_s = float(re.search(r"import torch ([0-9.]+) s", second).group(1))
        assert torch_s < 0.5, second  # already imported (a fresh process takes seconds here)
        wait_for(lambda: len(ready_pids()) == 2, "a new warm standby after the take-over")
        everyone = child_pids(up.pid)
        assert ready_pids()[1] in everyone and spare in everyone
        t0 = time.monotonic()
        os.killpg(up.pid, signal.SIGINT)
        out, _ = up.communicate(timeout=15)
        assert time.monotonic() - t0 < 5.0 and not any(_alive(k) for k in everyone), out
        assert "started geometry_node (pid %d) in the warm standby" % spare in out, out
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
