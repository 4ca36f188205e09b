"""`mix3d up <profile>`: start a profile's processes without the ros2 CLI, stop them all on Ctrl-C.

A profile is `config/<name>.yaml` (the same file the launch files read): an ordered process list
and each node's ROS parameters. Every child gets its own session (so a terminal's Ctrl-C reaches
only the launcher, which then stops the children in order) and a parent-death signal (so no
child outlives a killed launcher). Shutdown: SIGINT to all, SIGTERM after `grace_s`, SIGKILL
before `kill_s`: everything is gone within 5 s.

The profile also gets a CPU budget (`mix3d_ros.graph.cpu_budget`: torch threads per stage from the
machine's cores, logged at start) and respawn: a child that dies is started again after
`respawn_delay` s, doubling up to `respawn_max_delay` while it keeps dying within
`respawn_stable_s` of its start (what launch's `respawn` does, with a back-off). Exit code 2
(a parameter error) is not respawned: it would fail the same way again. A torch stage is
respawned in a warm standby when one is ready (`mix3d_ros.graph.standby`: a spare process that
already imported torch and transformers), so its first chunk comes back in seconds.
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

from mix3d_ros.graph.cpu_budget import describe, thread_budget, thread_env, usable_cores
from mix3d_ros.graph.graph_tools import node_command
from mix3d_ros.graph.standby import WARM_EXECUTABLES, WarmStandby

logger = logging.getLogger(__name__)

_SOURCE_CONFIG = Path(__file__).resolve().parents[2] / "config"
_PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class ProcessSpec:
    package: str
    executable: str
    name: str
    params: dict[str, Any] = field(default_factory=dict)
    env: dict[str, str] = field(default_factory=dict)
    respawn: bool = True


@dataclass(frozen=True)
class RespawnPolicy:
    delay_s: float = 0.5
    max_delay_s: float = 10.0
    stable_s: float = 30.0  # a child that lived this long starts over at delay_s
    standby_delay_s: float = 20.0  # the warm standby starts this long after the graph / a take-over


@dataclass(frozen=True)
class Profile:
    name: str
    description: str
    processes: tuple[ProcessSpec, ...]
    cores: int = 1
    budget: dict[str, int] = field(default_factory=dict)
    respawn: RespawnPolicy = field(default_factory=RespawnPolicy)
    standby: bool = True  # keep a warm standby for the torch stages (profile key `standby`)

    def budget_line(self) -> str:
        return describe(self.budget, self.cores)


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


def load_profile(name: str, checkpoint: str | None = None, overrides: list[str] | None = None,
                 cores: int | None = None) -> Profile:
    """Read a profile; ``checkpoint`` fills every node's `checkpoint` parameter;
    ``overrides`` are ``node.param=value`` strings (value parsed as YAML); ``cores`` replaces
    the profile's / this machine's core count in the CPU budget."""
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
    entries = []
    for i, entry in enumerate(data["processes"]):
        if not isinstance(entry, dict) or "executable" not in entry or "package" not in entry:
            raise ValueError(f"profile {path}: process {i} needs 'package' and 'executable'")
        name_ = entry.get("name", entry["executable"])
        p = dict(params.get(name_, {}))
        if checkpoint is not None and "checkpoint" in p:
            p["checkpoint"] = str(checkpoint)
        entries.append((entry, name_, p))
    unknown = set(params) - {n for _, n, _ in entries}
    if unknown:
        raise ValueError(f"profile {path}: parameters for unknown processes {sorted(unknown)}")
    n_cores = _cores(cores if cores is not None else data.get("cores", "auto"), path)
    budget = thread_budget([(n, e["executable"], p) for e, n, p in entries], n_cores)
    procs = []
    for entry, name_, p in entries:
        if name_ in budget:
            p["threads"] = budget[name_]
        procs.append(ProcessSpec(entry["package"], entry["executable"], name_, p,
                                 env=thread_env(budget.get(name_, 1)), respawn=bool(entry.get("respawn", True))))
    rs = data.get("respawn") or {}
    if not isinstance(rs, dict):
        raise ValueError(f"profile {path}: 'respawn' must be a mapping of delay_s / max_delay_s / stable_s")
    try:
        respawn = RespawnPolicy(**{k: float(v) for k, v in rs.items()})
    except TypeError as exc:
        raise ValueError(f"profile {path}: respawn: {exc}") from exc
    standby = data.get("standby", True)
    if not isinstance(standby, bool):
        raise ValueError(f"profile {path}: 'standby' must be true or false, got {standby!r}")
    return Profile(path.stem, str(data.get("description", "")), tuple(procs), n_cores, budget, respawn, standby)


def _cores(value, path) -> int:
    if value in (None, "auto", 0):
        return usable_cores()
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"profile {path}: 'cores' must be 'auto' or an integer >= 1, got {value!r}")
    return value


def _child_setup() -> None:
    os.setsid()
    try:  # Linux: the child gets SIGTERM if the launcher dies (no orphans)
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


class Launcher:
    def __init__(self, profile: Profile, grace_s: float = 3.0, kill_s: float = 4.5,
                 log_dir: str | None = None, standby: bool | None = None):
        self.profile = profile
        self.grace_s, self.kill_s = grace_s, kill_s
        self.params_dir = tempfile.mkdtemp(prefix=f"mix3d_up_{profile.name}_")
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.started_at: dict[str, float] = {}
        self.respawns: dict[str, int] = {}
        self._delay: dict[str, float] = {}
        self._due: dict[str, float] = {}  # name -> monotonic time of its next start
        warm = any(p.executable in WARM_EXECUTABLES and p.respawn for p in profile.processes)
        self.standby = WarmStandby(self._env({"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}),
                                   profile.respawn.standby_delay_s,
                                   str(Path(log_dir) / "standby.log") if log_dir else None, _child_setup) \
            if warm and (profile.standby if standby is None else standby) else None

    def commands(self) -> dict[str, list[str]]:
        return {p.name: node_command(p.executable, p.name, p.params, self.params_dir)
                for p in self.profile.processes}

    def start(self) -> None:
        logger.info("%s", self.profile.budget_line())
        self._cmds = self.commands()
        for name in self._cmds:
            self._start_one(name)
        if self.standby is not None:
            self.standby.schedule()

    @staticmethod
    def _env(extra: dict[str, str]) -> dict[str, str]:
        env = os.environ.copy()
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        env.update(extra)
        return env

    def _start_one(self, name: str, respawn: bool = False) -> None:
        spec = next(p for p in self.profile.processes if p.name == name)
        env = self._env(spec.env)
        log = str(Path(self.log_dir) / f"{name}.log") if self.log_dir else None
        cmd = self._cmds[name]
        if respawn and self.standby is not None:
            ros_args = cmd[cmd.index("--ros-args"):] if "--ros-args" in cmd else []
            proc = self.standby.take(spec.executable, [spec.executable, *ros_args], env, log)
            if proc is not None:
                self.procs[name], self.started_at[name] = proc, time.monotonic()
                logger.info("started %s (pid %d) in the warm standby", name, proc.pid)
                return
        mode = "a" if name in self.started_at else "w"  # a respawn keeps its predecessor's log
        out = open(log, mode) if log else None
        self.procs[name] = subprocess.Popen(cmd, env=env, preexec_fn=_child_setup, stdout=out,
                                            stderr=subprocess.STDOUT if out else None)
        self.started_at[name] = time.monotonic()
        logger.info("started %s (pid %d)", name, self.procs[name].pid)

    def supervise(self) -> None:
        """One look at the children: schedule the respawn of the dead, start those that are due."""
        now = time.monotonic()
        pol = self.profile.respawn
        if self.standby is not None:
            self.standby.tick(now)
        for name, p in self.procs.items():
            if p.poll() is None or name in self._due or self._delay.get(name) == float("inf"):
                continue
            spec = next(s for s in self.profile.processes if s.name == name)
            if not spec.respawn or p.returncode == 2:
                why = "exit code 2 is a configuration error" if p.returncode == 2 else "respawn is off"
                logger.error("%s exited with code %d; not respawned (%s); the others keep running",
                             name, p.returncode, why)
                self._delay[name] = float("inf")
                continue
            lived = now - self.started_at.get(name, now)
            delay = pol.delay_s if lived >= pol.stable_s or name not in self._delay else \
                min(pol.max_delay_s, 2 * self._delay[name])
            self._delay[name] = delay
            self._due[name] = now + delay
            logger.error("%s exited with code %d after %.1f s; respawning in %.1f s", name, p.returncode,
                         lived, delay)
        for name, due in list(self._due.items()):
            if now >= due:
                del self._due[name]
                self.respawns[name] = self.respawns.get(name, 0) + 1
                self._start_one(name, respawn=True)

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
        if self.standby is not None:
            self.standby.stop()
        for sig, until in ((signal.SIGINT, self.grace_s), (signal.SIGTERM, self.kill_s - 0.3)):
            if sig == signal.SIGTERM and self.alive():
                logger.warning("%s still running %.1f s after Ctrl-C; sending SIGTERM", self.alive(), self.grace_s)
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
            while not stop:
                self.supervise()  # first: the last child dying must schedule its respawn
                if not (self.alive() or self._due):
                    break
                time.sleep(0.1)
        finally:
            codes = self.stop()
            for s, h in old.items():
                signal.signal(s, h)
        failed = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT, 130)}
        return 0 if stop or not failed else 1
