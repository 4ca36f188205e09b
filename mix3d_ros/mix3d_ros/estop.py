"""The emergency stop on the ROS side: two std_srvs/Trigger services and a latched topic.

Every node that enforces the safety layer (sim_node in its native mode, ee_to_joint_node) builds
one `EStopLink` around its `SafetyFilter`:

- `~/estop` (Trigger) engages, `~/estop_release` (Trigger) releases. The service does not just
  flip this node's state: it publishes the new state on the latched `/mix3d/estop` topic, so one
  call stops every enforcing node, the caller's included;
- `/mix3d/estop` (std_msgs/Bool, reliable, transient local): True stops, False releases. Latched,
  so a node that starts (or respawns) while the stop is engaged starts stopped.

`on_change(engaged)` runs when the state changes (the node makes the robot hold there).
`callback_group`: the node's group for safety callbacks, which a thread of their own serves, so
an e-stop never waits behind the node's other work (planning, a flood of chunks).
"""
from __future__ import annotations

from collections.abc import Callable

from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from mix3d_core import contract
from mix3d_core.robot.safety import SafetyFilter

from .qos_bridge import topic_qos


class EStopLink:
    def __init__(self, node, safety: SafetyFilter, on_change: Callable[[bool], None] | None = None,
                 callback_group=None) -> None:
        self._node, self._safety, self._on_change = node, safety, on_change
        qos = topic_qos(contract.ESTOP_TOPIC)
        group = {"callback_group": callback_group}
        self._pub = node.create_publisher(Bool, contract.ESTOP_TOPIC, qos, **group)
        self._sub = node.create_subscription(Bool, contract.ESTOP_TOPIC, self._on_msg, qos, **group)
        node.create_service(Trigger, "~/estop", lambda req, res: self._serve(True, res), **group)
        node.create_service(Trigger, "~/estop_release", lambda req, res: self._serve(False, res), **group)

    def _serve(self, engaged: bool, res: Trigger.Response) -> Trigger.Response:
        self.set(engaged, source="service")
        self._pub.publish(Bool(data=engaged))
        res.success = True
        res.message = "emergency stop engaged" if engaged else "emergency stop released"
        return res

    def _on_msg(self, msg: Bool) -> None:
        self.set(bool(msg.data), source=contract.ESTOP_TOPIC)

    def set(self, engaged: bool, source: str) -> None:
        if not self._safety.set_estop(engaged):
            return
        log = self._node.get_logger()
        if engaged:
            log.error(f"EMERGENCY STOP engaged ({source}): holding position, dropping action chunks "
                      "until released (~/estop_release or False on /mix3d/estop)")
        else:
            log.warning(f"emergency stop released ({source}): executing action chunks again")
        if self._on_change is not None:
            self._on_change(engaged)
