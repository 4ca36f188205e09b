"""policy_node: geometry, encoder and action stages in one process, no internal topics.

`ros2 run mix3d_ros policy_node --ros-args -p checkpoint:=DIR`. Input: mix3d_msgs/Observation
(newest only) + latched instruction; output: `/mix3d/action_chunk`, stamped with the
observation's stamp. For equal observations and `noise_seed` it publishes the same chunk as
geometry_node -> encoder_node -> action_node.
"""
from __future__ import annotations

import sys
import time

from mix3d_ros.nodes import policy_io
from mix3d_ros import transport as tr
from mix3d_ros.nodes.policy_stage import INSTRUCTION_PARAMS, JOINT_PARAMS, NOISE_PARAMS, PolicyStage
from mix3d_ros.nodes.stage import POLICY_PARAMS, run_stage


class PolicyNode(PolicyStage):
    NAME = "policy_node"
    STAGE = "all"
    PARAMS = POLICY_PARAMS + JOINT_PARAMS + INSTRUCTION_PARAMS + NOISE_PARAMS

    def setup_stage(self) -> None:
        self.subscribe_instruction()
        self.pub = self.chunk_publisher()
        self.expect(self.p["observation_topic"])
        self.subscribe(tr.OBSERVATION, self.p["observation_topic"], self._on_obs, tr.qos_sensor_latest())

    def _on_obs(self, msg) -> None:
        t0 = time.monotonic()
        stamp, images, names, q = self.observation_arrays(msg)
        pobs = policy_io.policy_obs(self.policy, images, names, self.instruction, q)
        geo = self.policy.geometry(pobs["images"])  # [1, V*P, 2C] or None
        cond = self.policy.encode(pobs, geo=geo)
        self.denoise_and_publish(self.pub, cond, pobs["state"], stamp, t0)


def main(argv: list[str] | None = None) -> int:
    return run_stage(PolicyNode, argv)


if __name__ == "__main__":
    sys.exit(main())
