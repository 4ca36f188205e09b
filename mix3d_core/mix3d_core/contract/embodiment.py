"""An embodiment: one typed, serialisable description of a robot as the policy stack sees it.

It says what a robot is to the policy and to the data: its joints (names, position and velocity
limits), the state vector's layout, the action space (end-effector deltas over a subset of
x/y/z/roll/pitch/yaw, or joint positions; per-dimension scale and limits; an optional absolute
gripper as the last dimension), its cameras (names, resolution, the reference view), the control
rate and the gripper's range. Bags carry one in ``metadata.yaml`` (custom_data
``mix3d.embodiment``) and checkpoints in ``config.json`` (``PolicyConfig.embodiment``); whatever
holds neither is the WidowX (`contract.robots.WIDOWX`), the one robot that existed before.

`to_dict` / `from_dict` use plain JSON types (the one converter, `mix3d_core.dataclass_dict`),
so a driver in its own virtual environment reads it with the standard library: this module
imports nothing but the standard library and that converter (no numpy, no torch, no ROS).

Two embodiments are *compatible* when a policy for one can run on the other: same state layout,
same action space (kind and names), the cameras the policy reads, control rate and gripper range.
`check_compatible` raises one line naming both and the first difference; `fingerprint` hashes
every field (limits and resolutions too) for provenance.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, replace
from typing import Any, Mapping, Sequence

from mix3d_core.dataclass_dict import DictConfig

GRIPPER = "gripper"  # the action name of an absolute gripper command
EE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")
ACTION_KINDS = ("ee_delta", "joint_pos")
JOINT_KINDS = ("revolute", "prismatic")
STATE_QUANTITIES = ("position", "velocity")


def _finite(value: float) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _unique_names(names: Sequence[str], field: str) -> None:
    bad = [n for n in names if not isinstance(n, str) or not n]
    dup = sorted({n for n in names if list(names).count(n) > 1})
    if bad or dup:
        raise ValueError(f"{field} must be unique non-empty names, got {list(names)}")


@dataclass(frozen=True)
class JointSpec(DictConfig):
    """A joint: position limits [lower, upper] (rad or m) and speed limit (rad/s or m/s)."""

    name: str
    lower: float
    upper: float
    max_velocity: float
    kind: str = "revolute"

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("JointSpec.name must be non-empty")
        if not (_finite(self.lower) and _finite(self.upper)) or self.lower > self.upper:
            raise ValueError(f"JointSpec '{self.name}': lower/upper must be finite with lower <= upper, "
                             f"got [{self.lower}, {self.upper}]")
        if not _finite(self.max_velocity) or self.max_velocity <= 0:
            raise ValueError(f"JointSpec '{self.name}'.max_velocity must be > 0, got {self.max_velocity}")
        if self.kind not in JOINT_KINDS:
            raise ValueError(f"JointSpec '{self.name}'.kind must be one of {JOINT_KINDS}, got {self.kind!r}")


@dataclass(frozen=True)
class StateField(DictConfig):
    """One entry of the state vector: a joint's position or velocity."""

    joint: str
    quantity: str = "position"

    def __post_init__(self) -> None:
        if self.quantity not in STATE_QUANTITIES:
            raise ValueError(f"StateField '{self.joint}'.quantity must be one of {STATE_QUANTITIES}, "
                             f"got {self.quantity!r}")

    @property
    def label(self) -> str:
        """Its name in a state vector: the joint's for a position, ``<joint>.velocity`` otherwise."""
        return self.joint if self.quantity == "position" else f"{self.joint}.{self.quantity}"


@dataclass(frozen=True)
class ActionSpace(DictConfig):
    """kind: ``ee_delta`` (per-step end-effector deltas) or ``joint_pos`` (joint position targets).
    names: one per dimension, what an action chunk's JointTrajectory ``joint_names`` say.
    targets: per non-gripper dimension, the end-effector axis (`EE_AXES`) or the joint it commands.
    gripper: the last dimension is an absolute gripper command in the embodiment's gripper_range.
    scale: per dimension, physical units (m, rad) per action unit. lower / upper: per dimension."""

    kind: str
    names: tuple[str, ...]
    targets: tuple[str, ...]
    gripper: bool
    scale: tuple[float, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]

    def __post_init__(self) -> None:
        if self.kind not in ACTION_KINDS:
            raise ValueError(f"ActionSpace.kind must be one of {ACTION_KINDS}, got {self.kind!r}")
        _unique_names(self.names, "ActionSpace.names")
        n = len(self.names)
        for field in ("scale", "lower", "upper"):
            if len(getattr(self, field)) != n:
                raise ValueError(f"ActionSpace.{field} has {len(getattr(self, field))} entries for {n} names")
        if len(self.targets) != n - int(self.gripper):
            raise ValueError(f"ActionSpace.targets has {len(self.targets)} entries; {n} names"
                             f"{' with the gripper last' if self.gripper else ''} need {n - int(self.gripper)}")
        _unique_names(self.targets, "ActionSpace.targets")
        if self.kind == "ee_delta" and not set(self.targets) <= set(EE_AXES):
            raise ValueError(f"ActionSpace.targets of an ee_delta space must be axes of {EE_AXES}, "
                             f"got {list(self.targets)}")
        for i, (s, lo, hi) in enumerate(zip(self.scale, self.lower, self.upper)):
            if not _finite(s) or s <= 0 or not (_finite(lo) and _finite(hi)) or lo > hi:
                raise ValueError(f"ActionSpace '{self.names[i]}': scale must be > 0 and lower <= upper, "
                                 f"finite; got scale {s}, [{lo}, {hi}]")

    @property
    def dim(self) -> int:
        return len(self.names)


@dataclass(frozen=True)
class CameraSpec(DictConfig):
    """A camera: its name (``/camera/<name>/image_raw``) and native resolution."""

    name: str
    width: int
    height: int

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name:
            raise ValueError(f"CameraSpec.name must be non-empty without '/', got {self.name!r}")
        if self.width < 1 or self.height < 1:
            raise ValueError(f"CameraSpec '{self.name}': resolution must be >= 1, got {self.width}x{self.height}")


@dataclass(frozen=True)
class Embodiment(DictConfig):
    """A robot (module doc). `cameras` are in policy order; `reference_camera` is VGGT's reference
    view. `gripper_joints` are the joints the gripper command moves (not arm joints)."""

    name: str
    joints: tuple[JointSpec, ...]
    state: tuple[StateField, ...]
    action: ActionSpace
    cameras: tuple[CameraSpec, ...]
    reference_camera: str
    control_hz: float
    gripper_range: tuple[float, float] | None = None
    gripper_joints: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("Embodiment.name must be non-empty")
        for field in ("joints", "state", "cameras"):
            if not getattr(self, field):
                raise ValueError(f"Embodiment '{self.name}'.{field} must not be empty")
        _unique_names(self.joint_names, f"Embodiment '{self.name}'.joints names")
        joints = set(self.joint_names)
        unknown = [f.joint for f in self.state if f.joint not in joints]
        if unknown:
            raise ValueError(f"Embodiment '{self.name}'.state names joints {unknown} that are not in joints")
        _unique_names(self.state_names, f"Embodiment '{self.name}'.state")
        if self.action.kind == "joint_pos" and not set(self.action.targets) <= joints:
            raise ValueError(f"Embodiment '{self.name}'.action.targets {list(self.action.targets)} must be "
                             f"joints of {list(self.joint_names)}")
        _unique_names(self.camera_names, f"Embodiment '{self.name}'.cameras names")
        if self.reference_camera not in self.camera_names:
            raise ValueError(f"Embodiment '{self.name}'.reference_camera {self.reference_camera!r} is not "
                             f"one of its cameras {list(self.camera_names)}")
        if not _finite(self.control_hz) or self.control_hz <= 0:
            raise ValueError(f"Embodiment '{self.name}'.control_hz must be > 0, got {self.control_hz}")
        if self.gripper_range is not None and not (all(map(_finite, self.gripper_range))
                                                   and self.gripper_range[0] < self.gripper_range[1]):
            raise ValueError(f"Embodiment '{self.name}'.gripper_range must be (low, high) with low < high, "
                             f"got {self.gripper_range}")
        if self.action.gripper and self.gripper_range is None:
            raise ValueError(f"Embodiment '{self.name}': the action has a gripper, so gripper_range is needed")
        if not set(self.gripper_joints) <= joints:
            raise ValueError(f"Embodiment '{self.name}'.gripper_joints {list(self.gripper_joints)} must be "
                             f"joints of {list(self.joint_names)}")

    # ---- what the rest of the stack reads -------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def arm_joint_names(self) -> tuple[str, ...]:
        return tuple(n for n in self.joint_names if n not in self.gripper_joints)

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(f.label for f in self.state)

    @property
    def state_dim(self) -> int:
        return len(self.state)

    @property
    def action_names(self) -> tuple[str, ...]:
        return self.action.names

    @property
    def action_dim(self) -> int:
        return self.action.dim

    @property
    def camera_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_hz

    def joint(self, name: str) -> JointSpec:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(f"embodiment '{self.name}' has no joint {name!r}; joints: {list(self.joint_names)}")

    def with_cameras(self, names: Sequence[str],
                     sizes: Mapping[str, tuple[int, int]] | None = None) -> "Embodiment":
        """This robot seen through the cameras `names` (in that order; the first is the reference),
        at `sizes` ({name: (width, height)}) where given. A camera it does not describe otherwise
        gets the reference camera's resolution."""
        known = {c.name: c for c in self.cameras}
        ref = known[self.reference_camera]
        sizes = sizes or {}
        cams = tuple(CameraSpec(n, *sizes[n]) if n in sizes else known.get(n) or CameraSpec(n, ref.width, ref.height)
                     for n in names)
        return replace(self, cameras=cams, reference_camera=cams[0].name if cams else "")

    # ---- serialisation and identity -------------------------------------------------------------
    def to_json(self) -> str:
        """Canonical JSON (sorted keys, no spaces): what bags store and `fingerprint` hashes."""
        return json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base: "Embodiment | None" = None) -> "Embodiment":
        try:
            return super().from_dict(data, base=base)
        except TypeError as exc:  # a dataclass missing a required field says which
            raise ValueError(f"Embodiment: {exc}") from None

    @classmethod
    def from_json(cls, text: str) -> "Embodiment":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"embodiment is not valid JSON: {exc}") from exc
        return cls.from_dict(data)

    @property
    def fingerprint(self) -> str:
        """16 hex digits of the SHA-256 of `to_json`: equal exactly when every field is."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]

    def describe(self) -> str:
        return (f"'{self.name}' ({self.state_dim}-D state, {self.action_dim}-D {self.action.kind} action, "
                f"cameras {list(self.camera_names)})")


def first_difference(expected: Embodiment, got: Embodiment, cameras: Sequence[str] | None = None) -> str | None:
    """What keeps a policy for `expected` from running on `got` (None: nothing). `cameras` are the
    views the policy reads (default: all of `expected`'s); `got` must have them."""
    def names(xs: Sequence[str]) -> str:
        return f"{len(xs)} [{', '.join(xs)}]"

    if expected.state_names != got.state_names:
        return f"state {names(expected.state_names)} vs {names(got.state_names)}"
    if expected.action.kind != got.action.kind:
        return f"action kind {expected.action.kind} vs {got.action.kind}"
    if expected.action_names != got.action_names:
        return f"action {names(expected.action_names)} vs {names(got.action_names)}"
    needed = tuple(cameras) if cameras is not None else expected.camera_names
    missing = [c for c in needed if c not in got.camera_names]
    if missing:
        return f"cameras {list(needed)} needed, {list(got.camera_names)} present (missing {missing})"
    if not math.isclose(expected.control_hz, got.control_hz, rel_tol=1e-9):
        return f"control rate {expected.control_hz:g} Hz vs {got.control_hz:g} Hz"
    if expected.action.gripper and expected.gripper_range != got.gripper_range:
        return f"gripper range {expected.gripper_range} vs {got.gripper_range}"
    return None


class EmbodimentMismatch(ValueError):
    """A policy and the data it is given describe different robots (one line, both named)."""


def check_compatible(expected: Embodiment, got: Embodiment, what: str,
                     cameras: Sequence[str] | None = None) -> None:
    """Raise `EmbodimentMismatch` "<what>: embodiment <expected> != <got>: <first difference>"."""
    diff = first_difference(expected, got, cameras)
    if diff is not None:
        raise EmbodimentMismatch(f"{what}: embodiment {expected.describe()} does not match "
                                 f"{got.describe()}: {diff}")


def check_data(expected: Embodiment, what: str, *, joint_names: Sequence[str] | None = None,
               camera_names: Sequence[str] | None = None, needed_cameras: Sequence[str] | None = None,
               action_names: Sequence[str] | None = None) -> None:
    """Data that names no embodiment (a node's first JointState, its camera topics, a driver's
    action names) against the embodiment a policy is for: `EmbodimentMismatch` in one line naming
    the embodiment and what the data lack. Extra joints and cameras are fine (names are matched)."""
    problems = []
    if joint_names is not None:
        need = [f.joint for f in expected.state]
        missing = [j for j in dict.fromkeys(need) if j not in set(joint_names)]
        if missing:
            problems.append(f"joints {list(joint_names)} lack {missing}")
    if camera_names is not None:
        need = tuple(needed_cameras) if needed_cameras is not None else expected.camera_names
        missing = [c for c in need if c not in set(camera_names)]
        if missing:
            problems.append(f"cameras {list(camera_names)} lack {missing}")
    if action_names is not None and tuple(action_names) != expected.action_names:
        problems.append(f"action names {list(action_names)} are not {list(expected.action_names)}")
    if problems:
        raise EmbodimentMismatch(f"{what}: embodiment {expected.describe()} does not match the data: "
                                 + "; ".join(problems))


__all__ = ["ACTION_KINDS", "ActionSpace", "CameraSpec", "EE_AXES", "Embodiment", "EmbodimentMismatch", "GRIPPER",
           "JOINT_KINDS", "JointSpec", "STATE_QUANTITIES", "StateField", "check_compatible", "check_data",
           "first_difference"]
