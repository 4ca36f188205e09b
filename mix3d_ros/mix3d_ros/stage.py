"""What every mix3d node shares: typed parameters, diagnostics, safe callbacks, the entry point.

A node subclasses `Stage`, lists its `PARAMS`, and implements `setup()`. Callbacks wrapped with
`self.safe(...)` never raise into the executor: an exception is logged, counted as a drop and
the message is skipped, so one bad message cannot stop a node. `run_stage(cls)` is the console
entry point: exit 0 on Ctrl-C, exit 2 with a message naming the parameter when one is missing
or invalid (e.g. no `checkpoint`).
"""
from __future__ import annotations

import abc
import logging
import os
import sys
import time
from collections.abc import Callable
from typing import Any

from mix3d_ros.diagnostics import DIAGNOSTICS_TOPIC, StageMonitor
from mix3d_ros.params import Param, ParamError, declare_params
from mix3d_ros import transport as tr

COMMON_PARAMS = (
    Param("observation_topic", str, "/mix3d/observation", "synchronised observations from camera_node"),
    Param("max_age", float, 1.0, "drop inputs older than this (s) relative to the newest observation",
          min=1e-3),
    Param("missing_input_timeout", float, 2.0, "an input silent for this long (s) is reported missing",
          min=0.05),
    Param("diagnostics_period", float, 1.0, "seconds between /diagnostics messages", min=0.05),
)
POLICY_PARAMS = (
    Param("checkpoint", str, "", "policy checkpoint directory (VLAPolicy.save_pretrained)", required=True,
          check=lambda v: None if os.path.isdir(v) else f"directory '{v}' does not exist"),
    Param("device", str, "cpu", "torch device for the model"),
    Param("threads", int, 0, "torch CPU threads (0 = torch default)", min=0),
)


class Stage(abc.ABC):
    NAME = "stage"
    PARAMS: tuple[Param, ...] = ()

    def __init__(self, args: list[str] | None = None):
        import rclpy

        self.node = rclpy.create_node(self.NAME, cli_args=args)
        self.log = self.node.get_logger()
        self.p: dict[str, Any] = declare_params(self.node, COMMON_PARAMS + self.PARAMS)
        self.monitor = StageMonitor(self.NAME, self.monitored_inputs())
        self.diag_pub = tr.RawPublisher(self.node, tr.DIAGNOSTIC_ARRAY, DIAGNOSTICS_TOPIC, tr.qos_reliable(10))
        self.setup()
        self.node.create_timer(self.p["diagnostics_period"], self.safe(self.publish_diagnostics))

    # --- for subclasses ---------------------------------------------------------------------
    def monitored_inputs(self) -> dict[str, float]:
        """topic -> missing-input timeout (s) of the inputs this node needs."""
        return {}

    @abc.abstractmethod
    def setup(self) -> None:
        """Create the node's subscriptions, publishers and models (parameters are in self.p)."""

    # --- helpers ----------------------------------------------------------------------------
    def now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def publish_diagnostics(self) -> None:
        self.diag_pub.publish(self.monitor.to_msg(self.now_ns()))

    def safe(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapped(*a, **kw):
            try:
                return fn(*a, **kw)
            except Exception as exc:  # noqa: BLE001 - log, count, drop; the node keeps running
                self.monitor.dropped("error", f"{type(exc).__name__}: {exc}")
                self.log.error(f"{getattr(fn, '__name__', 'callback')} failed: {type(exc).__name__}: {exc}")
                return None
        return wrapped

    def subscribe(self, typename: str, topic: str, callback: Callable[[Any], None], qos,
                  monitored: bool = True):
        """Raw (fast) subscription; parse failures count as bad_message, callback errors as error."""
        safe_cb = self.safe(callback)

        def on_msg(msg):
            if monitored:
                self.monitor.received(topic)
            safe_cb(msg)

        def on_error(exc, raw):
            self.monitor.dropped("bad_message", f"{topic}: {exc}")
            self.log.error(f"dropping unparsable message on {topic}: {exc}")

        return tr.raw_subscription(self.node, typename, topic, on_msg, qos, on_error=on_error)

    def count_drops(self, drops: list[tuple[str, int, str]]) -> None:
        for stream, stamp, reason in drops:
            self.monitor.dropped(reason, f"{stream} stamp {stamp}")
            if reason == "stale":
                self.log.warn(f"dropped stale {stream} (stamp {stamp})", throttle_duration_sec=2.0)

    def destroy(self) -> None:
        self.node.destroy_node()


def run_stage(cls: type[Stage], argv: list[str] | None = None) -> int:
    """Console entry point of a node: spin until Ctrl-C / shutdown."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    argv = sys.argv if argv is None else argv
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rclpy.init(args=argv)
    stage = None
    try:
        try:
            stage = cls()  # node parameters come from the --ros-args given to rclpy.init
        except (ParamError, FileNotFoundError) as exc:
            print(f"[{cls.NAME}] error: {exc}", file=sys.stderr, flush=True)
            logging.getLogger(cls.NAME).error("%s", exc)
            return 2
        stage.log.info(f"{cls.NAME} started")
        t0 = time.monotonic()
        rclpy.spin(stage.node)
        stage.log.info(f"{cls.NAME} stopping after {time.monotonic() - t0:.1f} s")
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if stage is not None:
            stage.destroy()
        rclpy.try_shutdown()
    return 0
