"""The one way our executables spin until Ctrl-C / SIGTERM (stage nodes, recorder_node, sim_node)."""
from __future__ import annotations

from collections.abc import Callable


def spin_until_shutdown(spin: Callable[[], None]) -> bool:
    """Run ``spin()``; True if it returned by itself, False if the process was told to stop.

    Ctrl-C shuts the context down from rclpy's signal handler; a spin (or a callback) caught
    between two waits then fails on the dead context: that is the shutdown, not an error. Any
    other exception, while the context is still alive, propagates.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    try:
        spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        return False
    except Exception:
        if rclpy.ok():
            raise
        return False
    return True
