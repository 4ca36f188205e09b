"""Starting node processes and listening to topics from Python (tests, benchmarks, the launcher).

`node_command(exe, params)` builds the command line of a node executable with its parameters
written to a ROS parameter file; `Probe` is a small in-process rclpy node that records messages
of chosen topics (raw, parsed with the rosbags typestore) while being spun in a thread.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import Any

import yaml

from mix3d_core.procfs import child_pids  # also imported from here by the launcher tests
from mix3d_ros import transport as tr


def wait_until(pred: Callable[[], bool], timeout: float = 60.0, what: str = "condition") -> None:
    """Poll `pred` every 20 ms; TimeoutError naming `what` if it is still false after `timeout` s."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.02)
    raise TimeoutError(f"timed out after {timeout} s waiting for {what}")


def launcher_children(pid: int) -> dict[str, int]:
    """node name (its `__node:=` remap) -> pid, for the direct children of launcher process `pid`."""
    from pathlib import Path

    out = {}
    for c in child_pids(pid):
        try:
            # split on blanks too: a warm standby's title is the node's command in one string
            cmd = Path(f"/proc/{c}/cmdline").read_bytes().decode().replace("\0", " ").split()
        except FileNotFoundError:
            continue  # exited between the listing and the read
        name = next((a.split(":=")[1] for a in cmd if a.startswith("__node:=")), None)
        if name:
            out[name] = c
    return out


def entry_point(exe: str) -> str | None:
    """'module:function' of console script `exe`, or None when it is not installed."""
    for ep in entry_points(group="console_scripts"):
        if ep.name == exe:
            return ep.value
    return None


def node_command(exe: str, node_name: str | None = None, params: dict[str, Any] | None = None,
                 params_dir: str | None = None, inline: bool = False) -> list[str]:
    """Command line running executable ``exe`` with ``params`` (via a --params-file, or with
    ``inline`` as ``-p name:=value`` arguments: JSON values, which ROS parses as YAML)."""
    entry = entry_point(exe)
    module = None if entry is None else entry.partition(":")[0]
    if module is not None:
        cmd = [sys.executable, "-m", module]
    elif shutil.which(exe):
        cmd = [shutil.which(exe)]
    else:
        raise FileNotFoundError(f"no executable or console script named '{exe}' is installed")
    ros_args = ["--ros-args"]
    if node_name:
        ros_args += ["-r", f"__node:={node_name}"]
    if params and inline:
        for key, value in params.items():
            ros_args += ["-p", f"{key}:={json.dumps(value)}"]
    elif params:
        fd, path = tempfile.mkstemp(prefix=f"{node_name or exe}_", suffix=".yaml", dir=params_dir)
        with os.fdopen(fd, "w") as f:
            yaml.safe_dump({"/**": {"ros__parameters": dict(params)}}, f)
        ros_args += ["--params-file", path]
    return cmd + (ros_args if len(ros_args) > 1 else [])


def stop_processes(procs, timeout: float = 10.0) -> None:
    """Ctrl-C every process group that still runs, then SIGKILL what has not exited in `timeout` s."""
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


class Probe:
    """Records messages on topics; spun in a background thread. Use as a context manager."""

    def __init__(self, name: str = "mix3d_probe"):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self._own_context = not rclpy.ok()
        if self._own_context:
            rclpy.init()
        self.node = rclpy.create_node(name)
        self.lock = threading.Lock()
        self.msgs: dict[str, list[tuple[float, Any]]] = {}
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                if self._stop:
                    return
                raise

    def listen(self, typename: str, topic: str, qos=None, on_msg: Callable[[Any], None] | None = None) -> None:
        self.msgs.setdefault(topic, [])

        def cb(msg):
            with self.lock:
                self.msgs[topic].append((time.monotonic(), msg))
            if on_msg:
                on_msg(msg)

        tr.raw_subscription(self.node, typename, topic, cb, qos if qos is not None else tr.qos_reliable(10))

    def publisher(self, typename: str, topic: str, qos=None) -> tr.RawPublisher:
        return tr.RawPublisher(self.node, typename, topic, qos if qos is not None else tr.qos_reliable(10))

    def get(self, topic: str) -> list[Any]:
        with self.lock:
            return [m for _, m in self.msgs.get(topic, [])]

    def timed(self, topic: str) -> list[tuple[float, Any]]:
        with self.lock:
            return list(self.msgs.get(topic, []))

    def clear(self, topic: str | None = None) -> None:
        with self.lock:
            for t in [topic] if topic else list(self.msgs):
                self.msgs[t] = []

    def trigger(self, service: str, timeout: float = 30.0) -> tuple[float, Any]:
        """Call the std_srvs/Trigger `service`: (seconds until it answered, its response). The
        client is kept per service, so a second call's time is the server's, not the matching of
        a new client's DDS endpoints."""
        from std_srvs.srv import Trigger

        clients = self.__dict__.setdefault("_trigger_clients", {})
        if service not in clients:
            clients[service] = self.node.create_client(Trigger, service)
        client = clients[service]
        assert client.wait_for_service(timeout_sec=20), f"service {service} not available"
        t0 = time.monotonic()
        future = client.call_async(Trigger.Request())
        wait_until(future.done, timeout, what=service)
        return time.monotonic() - t0, future.result()

    def wait_for(self, pred: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return True
            time.sleep(0.05)
        return pred()

    def close(self) -> None:
        import rclpy

        self._stop = True
        self._thread.join(timeout=5)
        self.executor.shutdown()
        self.node.destroy_node()
        if self._own_context:
            rclpy.try_shutdown()

    def __enter__(self) -> "Probe":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def save_tiny_checkpoint(path: str, seed: int = 0, action_scale: float = 0.01, **config_kw: Any) -> str:
    """A randomly initialised tiny-preset policy checkpoint (tests and benchmarks only).

    Its action normaliser is fitted to deltas of std ``action_scale`` (gripper around 0.5), so
    the random policy moves the arm gently, like a trained one, instead of slamming it into limits.
    """
    import torch

    from mix3d_core.policy import PolicyConfig, VLAPolicy

    torch.manual_seed(seed)
    # no object tokens by default: a random VGGT has no trained object head to read, and these
    # checkpoints test the graph's plumbing and rates (pass geo_objects=8 for the preset's own)
    config_kw.setdefault("geo_objects", 0)
    return _fit_and_save(VLAPolicy(PolicyConfig.tiny(**config_kw)).eval(), path, action_scale)


def _fit_and_save(policy, path: str, action_scale: float) -> str:
    """Fit `policy`'s normalisers to random deltas of std `action_scale` (gripper in [0, 1]) and
    save it to `path`."""
    import torch

    c = policy.config.expert
    actions = torch.randn(64, c.horizon, c.action_dim) * action_scale  # [N, T, d_a]
    actions[..., -1] = torch.rand(64, c.horizon)
    policy.fit_normalizers(actions, torch.randn(64, c.state_dim) * 0.5)
    policy.save_pretrained(path)
    return path


def full_shaped_config():
    """PolicyConfig of a stand-in with the full preset's tensor shapes (benchmarks only): 518 px
    views, VGGT-1B's width (geometry tokens [1, 2 x 1369, 2048]), Qwen3-VL-4B's hidden size 2560
    and vision width 1024, the full action expert's width, but one layer each and a conv patch
    embedding instead of DINOv2, so a chunk costs seconds, not minutes, on a CPU. What moves
    between the graph's nodes has the sizes of the real thing; what is computed does not."""
    from mix3d_core.policy.config import preset

    return preset("full", expert_kw={"num_layers": 1},
                  vggt_kw={"depth": 1, "patch_embed": "conv", "enable_camera": False, "enable_depth": False,
                           "enable_point": False, "dpt_intermediate_layer_idx": (0, 0, 0, 0)},
                  mllm_kw={"model_dir": None, "num_hidden_layers": 1, "vision_depth": 1,
                           "deepstack_visual_indexes": (0,), "dtype": "float32"})


def save_full_shaped_checkpoint(path: str, seed: int = 0) -> str:
    """`full_shaped_config()` with random weights and fitted normalisers, saved to `path` (~1.2 GB)."""
    import torch

    from mix3d_core.policy import VLAPolicy

    torch.manual_seed(seed)
    return _fit_and_save(VLAPolicy(full_shaped_config(), load_backbone_weights=False).eval(), path, 0.02)


def fake_observation(stamp_ns: int, seed: int, size: int = 112, views=("primary", "wrist"), dof: int = 8):
    """A deterministic random Observation message (rosbags) for feeding the graph directly."""
    import numpy as np

    from mix3d_ros.input_guard import WX250S_JOINTS, WX250S_LOWER, WX250S_UPPER

    rng = np.random.default_rng(seed)
    imgs = {v: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for v in views}
    names = list(WX250S_JOINTS[:dof])
    # arm joints around zero, fingers inside their (centimetre) range: a state the nodes accept
    lo = np.maximum(np.asarray(WX250S_LOWER[:dof]), -0.5)
    hi = np.minimum(np.asarray(WX250S_UPPER[:dof]), 0.5)
    return tr.observation_msg(imgs, stamp_ns, joint_names=names,
                              joint_positions=lo + (hi - lo) * rng.uniform(0.0, 1.0, dof))
