"""Closed loop over loopback: sim_node + camera_node + the split graph, then + policy_node.

Chunks arrive at the control rate, the arm moves, every chunk's stamp is an observation's stamp,
no stage drops stale inputs; with geometry_node killed the robot holds position, and policy_node
then drives the same robot."""
from __future__ import annotations

import os
import signal
import subprocess
import time

import numpy as np
import pytest

from mix3d_ros import transport as tr
from mix3d_ros.nodes.diagnostics import status_values
from mix3d_ros.graph.graph_tools import Probe, node_command, save_tiny_checkpoint, stop_processes

pytestmark = [pytest.mark.ros, pytest.mark.slow]
pytest.importorskip("sim_bridge.ros.sim_node")

CHUNKS, OBS = "/mix3d/action_chunk", "/mix3d/observation"


def _start(exe, params, log_dir, name=None):
    log = open(log_dir / f"{name or exe}.log", "w")
    return subprocess.Popen(node_command(exe, None, params, str(log_dir)), start_new_session=True,
                            stdout=log, stderr=subprocess.STDOUT, env=os.environ | {"OMP_NUM_THREADS": "1"})


def _stop(procs):
    stop_processes(procs)


def _joints(probe):
    return np.array([np.asarray(m.position[:6]) for m in probe.get("/joint_states")])


def _check_loop(probe, seconds, logs):
    probe.clear()
    t0 = time.monotonic()
    time.sleep(seconds)
    chunks, obs = probe.get(CHUNKS), probe.get(OBS)
    rate = len(chunks) / (time.monotonic() - t0)
    assert rate > 3.0, (rate, logs())  # 5 Hz control
    obs_stamps = {tr.stamp_ns(o.header.stamp) for o in obs}
    late = [c for c in chunks if tr.stamp_ns(c.header.stamp) not in obs_stamps]
    assert len(late) <= 1, "chunk stamps must be observation stamps"  # the first may predate clear()
    q = _joints(probe)
    assert np.abs(q - q[0]).max() > 1e-3, "the arm does not move"


def _drops(values):
    return {k: values[k] for k in ("drops_stale", "drops_mismatch", "drops_error", "drops_bad_message")}


def _diag_values(probe, name):
    for msg in reversed(probe.get("/diagnostics")):
        got = status_values(msg, name)
        if got:
            return got[2]
    raise AssertionError(f"no diagnostics from {name}")


# timing of five processes on 2 shared cores; a real regression fails all three tries
@pytest.mark.flaky(reruns=2)
def test_closed_loop_split_graph_then_policy_node(tmp_path):
    ckpt = save_tiny_checkpoint(str(tmp_path / "ckpt"), seed=1)
    common = {"checkpoint": ckpt, "threads": 1, "diagnostics_period": 0.5, "max_age": 1.0}
    procs = {"sim_node": _start("sim_node", {"image_size": 112, "max_steps": 100000}, tmp_path),
             "camera_node": _start("camera_node", {"image_size": 112}, tmp_path),
             "geometry_node": _start("geometry_node", common, tmp_path),
             "encoder_node": _start("encoder_node", common, tmp_path),
             "action_node": _start("action_node", common, tmp_path)}
    logs = lambda: "\n".join(f"--- {p.name}\n{p.read_text()[-2500:]}" for p in tmp_path.glob("*.log"))  # noqa: E731
    probe = Probe("loop_probe")
    try:
        probe.listen(tr.TRAJECTORY, CHUNKS, tr.qos_reliable(10))
        probe.listen(tr.OBSERVATION, OBS, tr.qos_sensor())
        probe.listen(tr.JOINT_STATE, "/joint_states", tr.qos_sensor())
        probe.listen(tr.DIAGNOSTIC_ARRAY, "/diagnostics", tr.qos_reliable(50))
        assert probe.wait_for(lambda: len(probe.get(CHUNKS)) >= 5, 120), logs()
        time.sleep(1.0)  # start-up (discovery, first inputs) may drop a message; steady state may not
        stages = ("camera_node", "geometry_node", "encoder_node", "action_node")
        before = {n: _drops(_diag_values(probe, n)) for n in stages}
        _check_loop(probe, 4.0, logs)
        time.sleep(0.6)
        for name in stages:
            assert _drops(_diag_values(probe, name)) == before[name], (name, _diag_values(probe, name))

        # geometry_node dies: no chunks, the sim's watchdog holds the arm still, the others live
        os.killpg(procs["geometry_node"].pid, signal.SIGKILL)
        procs["geometry_node"].wait()
        # chunks already in flight when it died may still land (late under CPU load), and the
        # last one runs until the sim's watchdog (2 sim-seconds, more wall time when the loaded
        # sim lags real time) trips; then the arm must come to rest and stay there with no chunks
        deadline = time.monotonic() + 30.0
        while True:
            probe.clear()
            time.sleep(1.5)
            q = _joints(probe)
            if not probe.get(CHUNKS) and len(q) >= 5 and np.abs(q - q[0]).max() < 2e-3:
                break
            assert time.monotonic() < deadline, ("robot must hold position once chunks stop",
                                                 len(probe.get(CHUNKS)), q)
        assert "/mix3d/geometry" in _diag_values(probe, "encoder_node")["missing_inputs"]
        assert all(p.poll() is None for n, p in procs.items() if n != "geometry_node"), logs()

        # policy_node takes over the same robot
        procs["policy_node"] = _start("policy_node", common, tmp_path)
        assert probe.wait_for(lambda: len(probe.get(CHUNKS)) >= 5, 90), logs()
        time.sleep(1.0)
        before = _drops(_diag_values(probe, "policy_node"))
        _check_loop(probe, 4.0, logs)
        time.sleep(0.6)
        assert _drops(_diag_values(probe, "policy_node")) == before
    finally:
        probe.close()
        _stop(list(procs.values()))
