"""mix3d_core.procfs against real processes: a started child is listed, its memory is read, and a
process that has exited reads as gone."""
from __future__ import annotations

import os
import subprocess
import sys

from mix3d_core.procfs import child_pids, rss_mb


def test_child_pids_lists_a_started_child_and_drops_it_once_reaped():
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        assert child.pid in child_pids(os.getpid())
        assert rss_mb(child.pid) > 0.0
    finally:
        child.kill()
        child.wait()
    assert child.pid not in child_pids(os.getpid())
    assert rss_mb(child.pid) == 0.0  # exited and reaped: no /proc entry


def test_rss_mb_of_this_process_grows_with_an_allocation():
    before = rss_mb(os.getpid())
    block = bytearray(64 * 1024 * 1024)  # touched by bytearray's zero fill
    after = rss_mb(os.getpid())
    assert after - before > 48.0
    del block
