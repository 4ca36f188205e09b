"""A joint state (names, positions, velocities) -> the policy's state vector, by the embodiment's
state layout. The one place a state vector is assembled: the nodes' input checks
(`mix3d_ros.input_guard` re-exports `JointMapper` and `Rejected`), the bag index, evaluation.

Names are matched, not positions: a driver that lists joints in another order is reordered,
extra joints (a second arm, a pan-tilt head) are ignored, a missing one rejects the state. With
limits, positions must be finite and inside [lower - margin, upper + margin]: encoders slightly
past a soft limit are normal, a position far outside is a broken driver or a unit mix-up.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mix3d_core.contract.embodiment import Embodiment

# diagnostics counters of rejected inputs (the nodes count under these causes)
JOINT_NAMES, NONFINITE_INPUT, OUT_OF_LIMITS = "joint_names", "nonfinite_input", "out_of_limits"


class Rejected(ValueError):
    """An input or output that must be dropped; ``cause`` names its diagnostics counter."""

    def __init__(self, cause: str, message: str):
        super().__init__(message)
        self.cause = cause


def joint_order(names: Sequence[str], wanted: Sequence[str], count: int) -> np.ndarray:
    """Indices into a joint state of `count` values named `names` that give `wanted` in order;
    `Rejected(joint_names)` when a wanted joint is missing or the names do not fit the values."""
    names, wanted = list(names), list(wanted)
    if len(names) != count:
        raise Rejected(JOINT_NAMES, f"joint state has {len(names)} names for {count} positions")
    index = {n: i for i, n in enumerate(names)}
    if len(index) != len(names):
        raise Rejected(JOINT_NAMES, f"joint state names are not unique: {names}")
    missing = [n for n in wanted if n not in index]
    if missing:
        raise Rejected(JOINT_NAMES, f"joint state lacks {missing} (has {names}; the policy needs {wanted})")
    return np.array([index[n] for n in wanted], dtype=np.int64)


class JointMapper:
    """A JointState (names, positions) -> positions of `names` in that order, or `Rejected`
    (module doc: names matched, finiteness, limits plus margin)."""

    def __init__(self, names: Sequence[str], lower: Sequence[float], upper: Sequence[float],
                 margin: float = 0.1):
        self.names = tuple(names)
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        if not self.names or len(set(self.names)) != len(self.names):
            raise ValueError(f"joint names must be non-empty and unique, got {list(self.names)}")
        if lo.shape != (len(self.names),) or hi.shape != lo.shape:
            raise ValueError(f"{len(self.names)} joint names need as many lower and upper limits, got "
                             f"{lo.size} and {hi.size}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)) or margin < 0:
            raise ValueError(f"joint limits must be finite with lower <= upper and margin >= 0, got "
                             f"{lo.tolist()}, {hi.tolist()}, margin {margin}")
        self.lower, self.upper = lo - margin, hi + margin

    @classmethod
    def for_joints(cls, spec: Embodiment, joints: Sequence[str], margin: float = 0.1) -> "JointMapper":
        """The mapper of `joints` of embodiment `spec`, with its position limits."""
        js = [spec.joint(n) for n in joints]
        return cls(joints, [j.lower for j in js], [j.upper for j in js], margin)

    def __call__(self, names: Sequence[str], positions) -> np.ndarray:
        q_in = np.asarray(positions, dtype=np.float64).reshape(-1)
        q = q_in[joint_order(names, self.names, q_in.size)]  # [d] in policy order
        bad = np.nonzero(~np.isfinite(q))[0]
        if bad.size:
            raise Rejected(NONFINITE_INPUT, "joint state is not finite: " +
                           ", ".join(f"{self.names[i]}={q[i]}" for i in bad))
        out = np.nonzero((q < self.lower) | (q > self.upper))[0]
        if out.size:
            i = out[0]
            raise Rejected(OUT_OF_LIMITS, f"joint '{self.names[i]}' = {q[i]:.4g} is outside its limits "
                                          f"plus margin [{self.lower[i]:.4g}, {self.upper[i]:.4g}]"
                                          + (f" (and {out.size - 1} more)" if out.size > 1 else ""))
        return q


class StateAssembler:
    """JointState -> the state vector [d_s] of embodiment `spec` (its `state` layout: per entry a
    joint's position or velocity). Positions are checked as `JointMapper` does (limits unless
    `check_limits` is False: recorded data is taken as it was recorded); velocities, when the
    layout has any, must be present for every listed name and finite."""

    def __init__(self, spec: Embodiment, margin: float = 0.1, check_limits: bool = True):
        self.spec = spec
        self.pos_joints = tuple(dict.fromkeys(f.joint for f in spec.state if f.quantity == "position"))
        self.vel_joints = tuple(dict.fromkeys(f.joint for f in spec.state if f.quantity == "velocity"))
        self.mapper = JointMapper.for_joints(spec, self.pos_joints, margin) if check_limits and self.pos_joints \
            else None
        pos, vel = {n: i for i, n in enumerate(self.pos_joints)}, {n: i for i, n in enumerate(self.vel_joints)}
        # where each state entry comes from in [positions of pos_joints, velocities of vel_joints]
        self._take = np.array([pos[f.joint] if f.quantity == "position" else len(pos) + vel[f.joint]
                               for f in spec.state], dtype=np.int64)

    def __call__(self, names: Sequence[str], positions, velocities=None) -> np.ndarray:
        """float64 [d_s]; `Rejected` naming what is wrong."""
        parts = []
        if self.pos_joints:
            if self.mapper is not None:
                parts.append(self.mapper(names, positions))
            else:
                p = np.asarray(positions, dtype=np.float64).reshape(-1)
                parts.append(p[joint_order(names, self.pos_joints, p.size)])
        if self.vel_joints:
            v = np.asarray(velocities if velocities is not None else [], dtype=np.float64).reshape(-1)
            if v.size == 0:
                raise Rejected(JOINT_NAMES, f"joint state has no velocities; embodiment '{self.spec.name}' "
                                            f"needs those of {list(self.vel_joints)}")
            v = v[joint_order(names, self.vel_joints, v.size)]
            if not np.all(np.isfinite(v)):
                raise Rejected(NONFINITE_INPUT, f"joint velocities are not finite: {v.tolist()}")
            parts.append(v)
        return np.concatenate(parts)[self._take]


__all__ = ["JOINT_NAMES", "JointMapper", "NONFINITE_INPUT", "OUT_OF_LIMITS", "Rejected", "StateAssembler",
           "joint_order"]
