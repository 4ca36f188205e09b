"""A liveness signal from a node to the launcher that started it: a file whose mtime is the last beat.

A process can be alive and useless: a callback blocked forever (a read that never returns, a
deadlock) keeps the pid, so a launcher that only watches exit codes sees a healthy node. Every
`Stage` beats from its diagnostics timer, which runs in the node's executor: while the executor is
stuck the beats stop. The launcher (`mix3d_ros.graph.launcher`) names the file in the child's
environment (`MIX3D_HEARTBEAT_FILE`) and treats a node whose beats stopped for `hang_timeout_s` as
dead: it kills it and the respawn rule takes over.

A file, not a topic: it costs one `utime` per period, needs no DDS discovery between the launcher
and its children, and cannot be starved by the traffic it is meant to watch. Nodes started by
anything else (ros2 launch, by hand) have no such variable and beat nowhere.
"""
from __future__ import annotations

import os
import time

HEARTBEAT_ENV = "MIX3D_HEARTBEAT_FILE"


class Heartbeat:
    def __init__(self, path: str | None = None) -> None:
        self.path = path if path is not None else os.environ.get(HEARTBEAT_ENV) or None

    def beat(self) -> None:
        if self.path is None:
            return
        try:
            with open(self.path, "a"):
                pass
            os.utime(self.path)
        except OSError:  # the launcher's folder is gone (it is stopping): nobody is watching
            pass


def seconds_since_beat(path: str, now: float | None = None) -> float | None:
    """Seconds since the last beat written to ``path``; None before the first one."""
    try:
        mtime = os.stat(path).st_mtime
    except OSError:
        return None
    return (time.time() if now is None else now) - mtime
