"""`mix3d up <profile>`: start a profile's processes without the ros2 CLI, stop them all on Ctrl-C.

A profile is `config/<name>.yaml` (the same file the launch files read): an ordered process list
and each node's ROS parameters. Every child gets its own session (so a terminal's Ctrl-C reaches
only the launcher, which then stops the children in order) and a parent-death signal (so no
child outlives a killed launcher). Shutdown: SIGINT to all, SIGTERM after `grace_s`, SIGKILL
before `kill_s`: everything is gone within 5 s.
"""
from __future__ import annotations

import copy
import ctypes
import logging
import os
import shutil
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from mix3d_ros.graph_tools import node_command

logger = logging.getLogger(__name__)

_SOURCE_CONFIG = Path(__file__).resolve().parents[1] / "config"
_PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class ProcessSpec:
    package: str
    executable: str
    name: str
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Profile:
    name: str
    description: str
    processes: tuple[ProcessSpec, ...]


def config_dirs() -> list[Path]:
    dirs = [Path(p) / "share" / "mix3d_ros" / "config"
            for p in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep))]
    return [d for d in [_SOURCE_CONFIG, *dirs] if d.is_dir()]


def list_profiles() -> list[str]:
    return sorted({p.stem for d in config_dirs() for p in d.glob("*.yaml")})


def profile_path(name: str) -> Path:
    if name.endswith((".yaml", ".yml")) and Path(name).is_file():
        return Path(name)
    for d in config_dirs():
        if (d / f"{name}.yaml").is_file():
            return d / f"{name}.yaml"
    raise FileNotFoundError(f"no profile '{name}'; available: {list_profiles()} (in {[str(d) for d in config_dirs()]})")


def load_profile(name: str, checkpoint: str | None = None, overrides: list[str] | None = None) -> Profile:
    """Read a profile; ``checkpoint`` fills every node's `checkpoint` parameter;
    ``overrides`` are ``node.param=value`` strings (value parsed as YAML)."""
    path = profile_path(name)
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict) or not isinstance(data.get("processes"), list):
        raise ValueError(f"profile {path} needs a 'processes' list")
    params = copy.deepcopy(data.get("parameters") or {})
    for item in overrides or []:
        key, sep, value = item.partition("=")
        node, dot, pname = key.partition(".")
        if not sep or not dot or not node or not pname:
            raise ValueError(f"override {item!r} must look like node.param=value")
        params.setdefault(node, {})[pname] = yaml.safe_load(value)
    procs = []
    for i, entry in enumerate(data["processes"]):
        if not isinstance(entry, dict) or "executable" not in entry or "package" not in entry:
            raise ValueError(f"profile {path}: process {i} needs 'package' and 'executable'")
        name_ = entry.get("name", entry["executable"])
        p = dict(params.get(name_, {}))
        if checkpoint is not None and "checkpoint" in p:
            p["checkpoint"] = str(checkpoint)
        procs.append(ProcessSpec(entry["package"], entry["executable"], name_, p))
    unknown = set(params) - {p.name for p in procs}
    if unknown:
        raise ValueError(f"profile {path}: parameters for unknown processes {sorted(unknown)}")
    return Profile(path.stem, str(data.get("description", "")), tuple(procs))


def _child_setup() -> None:
    os.setsid()
    try:  # Linux: the child gets SIGTERM if the launcher dies (no orphans)
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


class Launcher:
    def __init__(self, profile: Profile, grace_s: float = 3.0, kill_s: float = 4.5,
                 log_dir: str | None = None):
        self.profile = profile
        self.grace_s, self.kill_s = grace_s, kill_s
        self.params_dir = tempfile.mkdtemp(prefix=f"mix3d_up_{profile.name}_")
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def commands(self) -> dict[str, list[str]]:
        return {p.name: node_command(p.executable, p.name, p.params, self.params_dir)
                for p in self.profile.processes}

    def start(self) -> None:
        env = os.environ.copy()
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        for name, cmd in self.commands().items():
            out = open(Path(self.log_dir) / f"{name}.log", "w") if self.log_dir else None
            self.procs[name] = subprocess.Popen(cmd, env=env, preexec_fn=_child_setup, stdout=out,
                                                stderr=subprocess.STDOUT if out else None)
            logger.info("started %s (pid %d)", name, self.procs[name].pid)

    def alive(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is None]

    def _signal_all(self, sig: int) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass

    def stop(self) -> dict[str, int]:
        """Stop every child (reverse start order); returns exit codes. All gone within kill_s."""
        t0 = time.monotonic()
        for sig, until in ((signal.SIGINT, self.grace_s), (signal.SIGTERM, self.kill_s - 0.3)):
            self._signal_all(sig)
            while self.alive() and time.monotonic() - t0 < until:
                time.sleep(0.05)
        if self.alive():
            logger.warning("killing %s (did not stop within %.1f s)", self.alive(), self.kill_s)
            self._signal_all(signal.SIGKILL)
        codes = {n: p.wait() for n, p in self.procs.items()}
        shutil.rmtree(self.params_dir, ignore_errors=True)
        logger.info("all %d processes stopped in %.2f s", len(codes), time.monotonic() - t0)
        return codes

    def run(self) -> int:
        """Start, then wait until Ctrl-C / SIGTERM or every child has exited."""
        stop = []
        old = {s: signal.signal(s, lambda *_: stop.append(1)) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self.start()
            reported: set[str] = set()
            while not stop and self.alive():
                for n, p in self.procs.items():
                    if p.poll() is not None and n not in reported:
                        reported.add(n)
                        logger.error("%s exited with code %d; the others keep running", n, p.returncode)
                time.sleep(0.1)
        finally:
            codes = self.stop()
            for s, h in old.items():
                signal.signal(s, h)
        failed = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT, 130)}
        return 0 if stop or not failed else 1
