"""ROS-free joint-trajectory following, the way a ros2_control JointTrajectoryController does it.

One `JointTrajectoryFollower` per controller (sim_node's joint_trajectory mode has one for the
arm, one for the gripper). Times are seconds on one clock (the sim clock in sim_node).

- `set_trajectory` replaces whatever is left of the current trajectory. The new one starts at
  `start` (a message's header.stamp; None or 0 = at receipt, as ros2_control reads a zero stamp);
  point i is due at start + time_from_start[i].
- Positions are interpolated linearly in time, from the commanded position at the moment of
  receipt to point 0 at its time, then from point to point; after the last point the follower
  holds it. Only positions are used: velocities and accelerations in a message are ignored
  (for position-only points a ros2_control JTC interpolates linearly as well).
- A trajectory that names a joint the follower does not drive, leaves one out, names one twice,
  has no points, a point of the wrong width, a non-finite position, or times that are negative
  or not strictly increasing is rejected whole (`TrajectoryRejected`, with the cause), as is one
  with a non-zero start that ends before it is received (ros2_control refuses those too): the
  current trajectory then goes on untouched. Joints may come in any order.
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np

# why a trajectory was rejected, each counted on its own (sim_node: "rejected_<cause>" on ~/stats)
REJECT_CAUSES = ("joint_names", "empty", "width", "nonfinite", "times", "expired")


class TrajectoryRejected(ValueError):
    def __init__(self, cause: str, message: str) -> None:
        super().__init__(message)
        self.cause = cause


class JointTrajectoryFollower:
    def __init__(self, joint_names: Sequence[str], position: np.ndarray) -> None:
        self.joint_names = tuple(joint_names)
        if len(set(self.joint_names)) != len(self.joint_names) or not self.joint_names:
            raise ValueError(f"JointTrajectoryFollower: joint names must be distinct and not empty, "
                             f"got {self.joint_names}")
        self.counts: Counter = Counter({"accepted": 0, "replaced": 0,
                                        **{f"rejected_{c}": 0 for c in REJECT_CAUSES}})
        self.reset(position)

    def reset(self, position: np.ndarray) -> None:
        """Hold `position` [n] from now on and forget the trajectory (episode reset)."""
        q = np.asarray(position, dtype=np.float64).reshape(-1)
        if q.shape != (len(self.joint_names),):
            raise ValueError(f"JointTrajectoryFollower: position must be [{len(self.joint_names)}], got {q.shape}")
        # knots (time, position); one knot at -inf = hold it forever
        self._t, self._q = np.array([-np.inf]), q[None].copy()

    @property
    def end_time(self) -> float:
        """When the current trajectory reaches its last point (-inf when only holding)."""
        return float(self._t[-1])

    def sample(self, t: float | np.ndarray) -> np.ndarray:
        """Commanded positions at time(s) `t`: [n] for a scalar, [len(t), n] for an array."""
        ts = np.atleast_1d(np.asarray(t, dtype=np.float64))
        # the last knot at or before each time (side="right": of two knots at one time, the later)
        i = np.clip(np.searchsorted(self._t, ts, side="right") - 1, 0, len(self._t) - 1)
        j = np.minimum(i + 1, len(self._t) - 1)
        with np.errstate(invalid="ignore", divide="ignore"):  # a -inf knot or a held last point
            span = self._t[j] - self._t[i]
            a = np.where((j > i) & np.isfinite(span) & (span > 0), (ts - self._t[i]) / span, 0.0)
        a = np.clip(a, 0.0, 1.0)[:, None]
        out = self._q[i] + a * (self._q[j] - self._q[i])
        return out[0] if np.ndim(t) == 0 else out

    def set_trajectory(self, names: Sequence[str], times: Sequence[float], positions: Sequence[Sequence[float]],
                       start: float | None, now: float) -> None:
        """Replace the rest of the current trajectory (see the module docstring); raises
        TrajectoryRejected (counted under its cause) and leaves the current one running."""
        try:
            t_new, q_new = self._validate(names, times, positions, start, now)
        except TrajectoryRejected as err:
            self.counts[f"rejected_{err.cause}"] += 1
            raise
        if now < self.end_time:
            self.counts["replaced"] += 1
        q_now = self.sample(now)
        if t_new[0] > now:  # ramp from where the command is now to point 0
            t_new, q_new = np.r_[now, t_new], np.vstack([q_now, q_new])
        # else the trajectory began in the past (a stamped start): the command joins it where it is now
        self._t, self._q = t_new, q_new
        self.counts["accepted"] += 1

    def _validate(self, names, times, positions, start, now) -> tuple[np.ndarray, np.ndarray]:
        names = list(names)
        if sorted(names) != sorted(self.joint_names):
            raise TrajectoryRejected("joint_names", f"trajectory joint_names {names} must name each of "
                                     f"{list(self.joint_names)} once (any order)")
        if len(times) == 0:
            raise TrajectoryRejected("empty", "trajectory has no points")
        rows = [np.asarray(p, dtype=np.float64).reshape(-1) for p in positions]
        if len(rows) != len(times) or any(r.shape != (len(names),) for r in rows):
            raise TrajectoryRejected("width", f"every trajectory point needs {len(names)} positions, got "
                                     f"{[r.size for r in rows]}")
        q = np.stack(rows)[:, [names.index(n) for n in self.joint_names]]  # [T, n] in our joint order
        if not np.all(np.isfinite(q)):
            raise TrajectoryRejected("nonfinite", "trajectory positions contain NaN or inf")
        tfs = np.asarray(times, dtype=np.float64)
        if not np.all(np.isfinite(tfs)) or tfs[0] < 0 or np.any(np.diff(tfs) <= 0):
            raise TrajectoryRejected("times", f"trajectory time_from_start must be >= 0 and strictly increasing, "
                                     f"got {tfs.tolist()}")
        t0 = now if not start else float(start)
        if start and t0 + tfs[-1] < now:
            raise TrajectoryRejected("expired", f"trajectory starting at {t0:.3f} ends at {t0 + tfs[-1]:.3f}, "
                                     f"before it was received ({now:.3f})")
        return t0 + tfs, q
