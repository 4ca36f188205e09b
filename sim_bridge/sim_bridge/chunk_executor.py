"""ROS-free action-chunk execution for the robot side: replace, drop stale, watchdog, hold.

Times are seconds on one clock (the sim clock in sim_node). A chunk holds T points at spacing dt,
meant to start right after it is accepted. Each control tick of length `period` executes the points
that fall inside that tick's window: end-effector deltas inside a window add up (so a chunk's motion
is kept whatever its dt), the gripper (absolute) takes the window's last value; for absolute
joint-position chunks every dimension takes the window's last value.

The gripper (the last dimension in both control modes) is absolute in [0, 1]; a value outside it
is clamped here, on the robot side, and counted (`gripper_clamps`), so what is executed and
published as executed is always in range whatever the policy sent.

The blind horizon: a live graph replans every control period, so a chunk that is still being
executed `max_blind_steps` ticks after it arrived means the policy stopped (a stage died, the
network broke). The executor then holds instead of playing the rest of an old plan open-loop,
which after a stage crash meant ~2 s of motion nobody was watching. 0 (no cap) is for callers
that execute k steps per plan by design (lockstep evaluation).
"""
from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mix3d_core.processor.actions import GRIPPER_RANGE

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ActionChunk:
    stamp: float  # time of the observation the chunk was computed from
    dt: float
    actions: np.ndarray  # [T, 7]

    def __post_init__(self) -> None:
        if self.actions.ndim != 2 or self.actions.shape[0] == 0 or self.actions.shape[1] != 7:
            raise ValueError(f"ActionChunk.actions must be [T>0, 7], got {self.actions.shape}")
        if not np.all(np.isfinite(self.actions)):
            raise ValueError("ActionChunk.actions contains NaN or inf")
        if not self.dt > 0:
            raise ValueError(f"ActionChunk.dt must be positive, got {self.dt}")


@dataclass
class ExecutorStats:
    accepted: int = 0
    replaced: int = 0  # chunks cut short by a newer one
    dropped_stale: int = 0
    rejected: int = 0  # malformed chunks
    watchdog_trips: int = 0
    blind_holds: int = 0  # chunks stopped at the blind horizon (no newer chunk in time)
    ticks_executed: int = 0
    ticks_held: int = 0
    gripper_clamps: int = 0  # ticks whose gripper command was outside [0, 1]


class ChunkExecutor:
    def __init__(self, period: float, *, stale_threshold: float, watchdog_timeout: float,
                 delta_dims: int = 6, max_blind_steps: int = 0,
                 warn: Callable[[str, str], None] | None = None) -> None:
        """warn(cause, message): where warnings go (sim_node: its ROS logger, throttled per cause)."""
        if period <= 0 or stale_threshold < 0 or watchdog_timeout <= 0 or max_blind_steps < 0:
            raise ValueError("ChunkExecutor: period and watchdog_timeout must be > 0, stale_threshold and "
                             "max_blind_steps >= 0")
        self.period, self.stale_threshold, self.watchdog_timeout = period, stale_threshold, watchdog_timeout
        self.max_blind_steps = int(max_blind_steps)
        self.warn = warn or (lambda cause, message: log.warning("%s", message))
        self.delta_dims = delta_dims  # leading dims that are per-step deltas (6 for EE, 0 for joints)
        self.stats = ExecutorStats()
        self._chunk: ActionChunk | None = None
        self._ticks = 0  # ticks of the current chunk already executed
        self._received_at = -np.inf
        self._tripped = False

    def clear(self) -> None:
        """Forget the current chunk (episode reset)."""
        self._chunk, self._ticks, self._received_at, self._tripped = None, 0, -np.inf, False

    def submit(self, chunk: ActionChunk, now: float, newest_obs_stamp: float) -> bool:
        """Accept a chunk (replacing the rest of the current one) unless it is stale; returns accepted."""
        if chunk.stamp < newest_obs_stamp - self.stale_threshold:
            self.stats.dropped_stale += 1
            self.warn("stale_chunk", f"dropped stale action chunk: stamp {chunk.stamp:.3f} is "
                      f"{newest_obs_stamp - chunk.stamp:.3f} s older than the newest observation "
                      f"{newest_obs_stamp:.3f} (stale_threshold {self.stale_threshold} s)")
            return False
        if self._chunk is not None and self._remaining() > 0:
            self.stats.replaced += 1
        self._chunk, self._ticks, self._received_at, self._tripped = chunk, 0, now, False
        self.stats.accepted += 1
        return True

    def _remaining(self) -> int:
        if self._chunk is None:
            return 0
        n_ticks = int(np.ceil(len(self._chunk.actions) * self._chunk.dt / self.period - 1e-9))
        return max(0, n_ticks - self._ticks)

    @property
    def received_at(self) -> float:
        """When the current chunk was accepted (-inf: none since the last clear)."""
        return self._received_at

    @property
    def active(self) -> bool:
        return self._remaining() > 0 and not self._tripped

    def next_action(self, now: float) -> np.ndarray | None:
        """The action for the tick starting at `now`, or None: hold (no chunk, finished, or watchdog)."""
        if self._chunk is None or self._remaining() == 0:
            self.stats.ticks_held += 1
            return None
        if now - self._received_at > self.watchdog_timeout:
            if not self._tripped:
                self._tripped = True
                self.stats.watchdog_trips += 1
                self.warn("watchdog", f"watchdog: no action chunk for {now - self._received_at:.2f} s, "
                          "holding position")
            self.stats.ticks_held += 1
            return None
        if self.max_blind_steps and self._ticks >= self.max_blind_steps:
            if not self._tripped:
                self._tripped = True
                self.stats.blind_holds += 1
                self.warn("blind", f"no new action chunk after {self._ticks} control periods "
                          f"(max_blind_steps {self.max_blind_steps}): holding position")
            self.stats.ticks_held += 1
            return None
        c = self._chunk
        t0, t1 = self._ticks * self.period, (self._ticks + 1) * self.period
        times = np.arange(len(c.actions)) * c.dt
        sel = np.nonzero((times >= t0 - 1e-9) & (times < t1 - 1e-9))[0]
        self._ticks += 1
        if sel.size == 0:  # chunk sparser than ticks: nothing new this tick, keep the last absolute values
            prev = np.nonzero(times < t0 - 1e-9)[0]
            out = c.actions[prev[-1]].copy()
            out[:self.delta_dims] = 0.0
        else:
            out = c.actions[sel[-1]].copy()
            out[:self.delta_dims] = c.actions[sel, :self.delta_dims].sum(axis=0)
        lo, hi = GRIPPER_RANGE  # the policy side clamps to the same range before publishing
        if not lo <= out[-1] <= hi:
            self.stats.gripper_clamps += 1
            out[-1] = float(np.clip(out[-1], lo, hi))
        self.stats.ticks_executed += 1
        return out
