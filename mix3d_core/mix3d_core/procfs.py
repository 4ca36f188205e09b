"""Process facts read from Linux's /proc (child processes, resident memory), for tools that watch
the processes they start: the node launcher and graph tests, and the training benchmark's
memory meter. ROS-free, so both mix3d_core's benchmarks and mix3d_ros use it."""
from __future__ import annotations

from pathlib import Path


def child_pids(pid: int) -> list[int]:
    """Direct children of process `pid`, from /proc/<pid>/task/*/children.

    A thread can exit between the task listing and the read of its `children` file (a launcher's
    threads come and go), so a vanished task is skipped rather than raised."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:  # FileNotFoundError / ProcessLookupError: the task is gone
            continue
    return out


def rss_mb(pid: int) -> float:
    """Resident memory of process `pid` in MiB (VmRSS); 0.0 when it has exited."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0
