"""Base of the nodes that run a part of the policy: checkpoint loading, the stamp gate fed by
observations, the latched instruction, and the internal topic names and QoS."""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from mix3d_ros import policy_io
from mix3d_ros import transport as tr
from mix3d_ros.gating import StampGate
from mix3d_ros.params import Param
from mix3d_ros.stage import Stage

GEOMETRY_TOPIC = "/mix3d/geometry"
CONDITIONING_TOPIC = "/mix3d/conditioning"
ACTION_TOPIC = "/mix3d/action_chunk"
INSTRUCTION_TOPIC = "/mix3d/instruction"

INSTRUCTION_PARAMS = (
    Param("instruction", str, "", "instruction used until one arrives on instruction_topic"),
    Param("instruction_topic", str, INSTRUCTION_TOPIC, "latched std_msgs/String instruction"),
)
NOISE_PARAMS = (
    Param("noise_seed", int, -1, "flow noise seed; >= 0 makes noise a function of (seed, observation "
          "stamp), so equal observations give equal chunks; -1 = random", min=-1),
    Param("num_steps", int, 0, "Euler denoising steps (0 = the checkpoint's default)", min=0),
    Param("action_topic", str, ACTION_TOPIC, "output action chunks (trajectory_msgs/JointTrajectory)"),
)


def internal_qos():
    """Internal tensor topics: reliable, shallow (a stage only wants the newest work)."""
    return tr.qos_reliable(depth=2)


class PolicyStage(Stage):
    STAGE = "all"

    def setup(self) -> None:
        self.gate = StampGate(self.p["max_age"])
        self.policy = policy_io.load_stage_policy(self.p["checkpoint"], self.STAGE, self.p["device"],
                                                  self.p["threads"])
        self.log.info(f"loaded {self.STAGE} stage of {self.p['checkpoint']} "
                      f"(fusion {self.policy.config.fusion}, preset {self.policy.config.preset})")
        self.setup_stage()

    def setup_stage(self) -> None:
        """Subclasses create their topics here (self.policy and self.gate exist)."""

    # --- observations -------------------------------------------------------------------------
    def observation_arrays(self, msg) -> tuple[int, np.ndarray, list[str], np.ndarray]:
        """(stamp, views [V, H, W, 3], view names, joint positions); feeds the stamp gate."""
        stamp = tr.stamp_ns(msg.header.stamp)
        self.gate.observe(stamp)
        images, names, q = tr.observation_arrays(msg)
        return stamp, images, names, q

    def expect(self, topic: str) -> None:
        self.monitor.expect(topic, self.p["missing_input_timeout"])

    # --- instruction --------------------------------------------------------------------------
    def subscribe_instruction(self) -> None:
        self.instruction = self.p["instruction"]
        self.subscribe(tr.STRING, self.p["instruction_topic"], self._on_instruction,
                       tr.qos_reliable(depth=1, latched=True), monitored=False)

    def _on_instruction(self, msg) -> None:
        if msg.data != self.instruction:
            self.log.info(f"instruction: {msg.data!r}")
        self.instruction = msg.data

    # --- outputs ------------------------------------------------------------------------------
    def chunk_publisher(self):
        return tr.RawPublisher(self.node, tr.TRAJECTORY, self.p["action_topic"], tr.qos_reliable(depth=1))

    def denoise_and_publish(self, pub, cond, state, stamp: int, t0: float) -> None:
        noise = policy_io.noise_for(self.policy, stamp, self.p["noise_seed"])
        actions = self.policy.denoise(cond, state, noise, self.p["num_steps"] or None)  # [1, T, d_a]
        pub.publish(policy_io.chunk_msg(self.policy, actions, stamp))
        self.monitor.published(self.p["action_topic"], time.monotonic() - t0)

    def state_tensor(self, q: np.ndarray) -> Any:
        import torch

        d = self.policy.config.expert.state_dim
        if q.shape != (d,):
            raise ValueError(f"observation joint state has {q.size} positions, the policy needs {d}")
        return torch.from_numpy(q.astype(np.float32)).unsqueeze(0)  # [1, d_s]

