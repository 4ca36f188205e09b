"""The `mix3d` command lists its verbs; mix3d_core never imports rclpy."""
from __future__ import annotations

import subprocess
import sys


def test_help_lists_verbs():
    out = subprocess.run([sys.executable, "-m", "mix3d_core.cli.main", "--help"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "info" in out.stdout and "plumbing-check" in out.stdout
    assert "unavailable" not in out.stdout, out.stdout


def test_info_runs():
    out = subprocess.run([sys.executable, "-m", "mix3d_core.cli.main", "info"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "torch" in out.stdout, out.stdout + out.stderr


def test_core_never_imports_rclpy():
    code = (
        "import importlib, pkgutil, sys, mix3d_core\n"
        "for m in pkgutil.walk_packages(mix3d_core.__path__, 'mix3d_core.'):\n"
        "    importlib.import_module(m.name)\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy', 'mix3d_ros')]\n"
        "assert not bad, bad\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
