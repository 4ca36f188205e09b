"""sim_node on /diagnostics: every counter of its ~/stats as a key of one DiagnosticStatus.

The status is built by the stage nodes' `StageMonitor` (mix3d_ros.nodes.diagnostics), so it is
named like theirs (``mix3d/<node name>``), `status_values` reads it, and the received-message
rates of the command topics come with it. What differs is the content: sim_node's counters
(chunk executor, safety layer, trajectory followers) instead of the stages' drop reasons, and
ERROR while the emergency stop is engaged (`estop`: engaged / released), as ee_to_joint_node.
"""
from __future__ import annotations

from collections.abc import Callable

from mix3d_core import contract as c
from mix3d_ros.nodes.diagnostics import ERROR, OK, StageMonitor
from mix3d_ros.qos_bridge import topic_qos
from mix3d_ros.transport import RawPublisher

from .wire import seconds_to_ns


class SimHealth(StageMonitor):
    def __init__(self, node, counters: Callable[[], dict], period: float, callback_group=None) -> None:
        if not period > 0:
            raise ValueError(f"SimNode: diagnostics_period must be > 0, got {period}")
        super().__init__(node.get_name())
        self._node, self._counters = node, counters
        self.pub = RawPublisher(node, c.DIAGNOSTIC_ARRAY, c.DIAGNOSTICS_TOPIC, topic_qos(c.DIAGNOSTICS_TOPIC))
        node.create_timer(period, self.publish, callback_group=callback_group)

    def status(self) -> tuple[int, str, dict[str, str]]:
        # the monitor's uptime and input rates; not its drop reasons and graph faults (all 0 here)
        _, _, base = super().status()
        values = {k: v for k, v in base.items() if k.startswith(("uptime_s", "rate_in ", "received "))}
        counters = self._counters()
        values.update({k: str(v) for k, v in counters.items() if k != "estop"})
        if "estop" in counters:  # the chunk modes; joint_trajectory has none (the adapter in front has)
            values["estop"] = "engaged" if counters["estop"] else "released"
        if counters.get("estop"):
            return ERROR, "emergency stop engaged: holding position, dropping action chunks", values
        return OK, "running", values

    def publish(self) -> None:
        env = self._node.env
        t_ns = seconds_to_ns(self._node.sim_time) if env is not None else 0
        self.pub.publish(self.to_msg(t_ns))


class CauseLog:
    """sim_node's warnings, throttled per cause: rclpy throttles per logger and call site, so each
    cause gets its own child logger and a flood of one cause cannot hide another."""

    def __init__(self, logger) -> None:
        self.logger, self._children = logger, {}

    def __call__(self, cause: str, message: str, error: bool = False) -> None:
        child = self._children.get(cause)
        if child is None:
            child = self._children[cause] = self.logger.get_child(cause)
        if error:
            child.error(message, throttle_duration_sec=2.0)
        else:
            child.warning(message, throttle_duration_sec=2.0)
