"""Arm kinematics of the joint-space adapter, from a robot description (MJCF or URDF) alone.

The description is loaded into MuJoCo (which reads both formats) and cut down to the arm: the
joints not named in `arm_joints` (fingers, a second arm) become rigid, actuators, equalities,
tendons, sensors and keyframes go. Poses are in the robot base frame (the description's root
body, or `base_frame`), the frame the policy's end-effector deltas and the safety workspace use.

- End-effector frame: a site of the description, or one added on a body at an offset
  (`add_ee_site`, the sim's rule: a body named exactly so or `<prefix>/<name>`).
- Joint limits: the description's ranges (an unlimited joint, e.g. a URDF `continuous` one, is
  +-inf). Velocity limits: URDF `<limit velocity=...>` where given; MJCF has none, and those
  joints are NaN here, which the caller replaces by its own limit (`max_joint_velocity`).
- IK: differential IK by mink, a QP per iteration (solver daqp) with `mink.ConfigurationLimit`
  (joint limits) and `mink.VelocityLimit`. One IK call covers one control step of `dt` seconds:
  the first iteration may use the whole v * dt of every joint, each later one what is left of it
  (`ik`), so the result never moves a joint faster than its limit over the step.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import mink
import mujoco
import numpy as np

from mix3d_core.robot.rotations import rpy_to_mat  # noqa: F401 - the actions' one convention

ROT_WEIGHT = 0.5  # metres per radian: orientation error against position error (as the sim's IK)
_CONVERGED = (2e-4, 2e-3)  # stop iterating below this position (m) / orientation (rad) error
_MOVABLE = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))  # what an arm joint may be


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    """The angle (rad) of the rotation between two rotation matrices."""
    cos = (float(np.trace(a @ b.T)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, cos)))


def is_urdf(path: str | Path) -> bool:
    return ET.parse(path).getroot().tag == "robot"


def urdf_velocity_limits(path: str | Path) -> dict[str, float]:
    """joint name -> `<limit velocity>` of a URDF (joints without one are left out)."""
    out = {}
    for joint in ET.parse(path).getroot().iter("joint"):
        limit = joint.find("limit")
        if limit is not None and limit.get("velocity") is not None and float(limit.get("velocity")) > 0:
            out[joint.get("name")] = float(limit.get("velocity"))
    return out


def load_description(path: str | Path) -> mujoco.MjSpec:
    """An MJCF or URDF file as an MjSpec. A URDF loses its visual and collision geometry (meshes
    behind package:// cannot be found and kinematics needs none) and keeps the links of fixed
    joints as bodies (so an end-effector link such as `ee_gripper_link` can be named)."""
    path = Path(path)
    try:
        urdf = is_urdf(path)
    except ET.ParseError as exc:  # a SyntaxError: say it as the bad input it is
        raise ValueError(f"robot description {path} is not valid XML: {exc}") from exc
    if not urdf:
        return mujoco.MjSpec.from_file(str(path))
    root = ET.parse(path).getroot()
    for link in root.iter("link"):
        for geometry in link.findall("visual") + link.findall("collision"):
            link.remove(geometry)
    for old in root.findall("mujoco"):
        root.remove(old)
    ET.SubElement(ET.SubElement(root, "mujoco"), "compiler", fusestatic="false", discardvisual="true")
    spec = mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    spec.compiler.boundmass, spec.compiler.boundinertia = 1e-6, 1e-9  # massless links still compile
    return spec


def find_body(spec: mujoco.MjSpec, name: str):
    """The body called `name` or `<prefix>/name` (attached or namespaced models)."""
    for body in spec.bodies:
        if body.name == name or body.name.endswith("/" + name):
            return body
    raise ValueError(f"robot description has no body named {name!r} (or '<prefix>/{name}')")


def add_ee_site(spec: mujoco.MjSpec, site: str, body: str, offset: Sequence[float]) -> str:
    """Make sure `site` exists: kept when the description has it, else added on `body` at `offset`
    (metres, in that body's frame). Returns the site's name."""
    if not any(s.name == site for s in spec.sites):
        find_body(spec, body).add_site(name=site, pos=[float(v) for v in offset], size=[0.005])
    return site


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray  # [n] arm joints
    pos_error: float  # metres, solved site position to the target
    rot_error: float  # radians
    iterations: int


class ArmKinematics:
    """FK and velocity-limited IK of one end-effector frame over the arm joints `arm_joints`."""

    def __init__(self, description_path: str | Path, arm_joints: Sequence[str], *, ee_site: str = "gripper_site",
                 ee_body: str = "gripper_link", ee_offset: Sequence[float] = (0.105, 0.0, 0.0),
                 base_frame: str = "", iterations: int = 20, damping: float = 1e-6) -> None:
        self.path = str(description_path)
        self.joint_names = tuple(arm_joints)
        if not self.joint_names or len(set(self.joint_names)) != len(self.joint_names):
            raise ValueError(f"arm joints must be non-empty and unique, got {list(self.joint_names)}")
        if iterations < 1 or damping < 0:
            raise ValueError(f"IK iterations must be >= 1 and damping >= 0, got {iterations}, {damping}")
        spec = load_description(self.path)
        self.site = add_ee_site(spec, ee_site, ee_body, ee_offset)
        self.model = self._arm_only(spec).compile()
        m = self.model
        ids = []
        for name in self.joint_names:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
            if jid < 0 or int(m.jnt_type[jid]) not in _MOVABLE:
                raise ValueError(f"robot description {self.path} has no hinge or slide joint {name!r}")
            ids.append(jid)
        self._qadr = m.jnt_qposadr[ids].copy()
        limited = m.jnt_limited[ids].astype(bool)
        self.lower = np.where(limited, m.jnt_range[ids, 0], -np.inf)
        self.upper = np.where(limited, m.jnt_range[ids, 1], np.inf)
        urdf_vel = urdf_velocity_limits(self.path) if is_urdf(self.path) else {}
        self.velocity = np.array([urdf_vel.get(n, np.nan) for n in self.joint_names])  # [n], NaN = none given
        self._base = self._base_body(base_frame)
        self._data = mujoco.MjData(m)
        mujoco.mj_kinematics(m, self._data)
        self._R_base = self._data.xmat[self._base].reshape(3, 3).copy()
        self._p_base = self._data.xpos[self._base].copy()
        self._site_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, self.site)
        self.iterations, self.damping = int(iterations), float(damping)
        self._config = mink.Configuration(m)
        self._task = mink.FrameTask(self.site, "site", position_cost=1.0, orientation_cost=ROT_WEIGHT)
        self._position_limit = mink.ConfigurationLimit(m)
        self._velocity: np.ndarray | None = None

    def _arm_only(self, spec: mujoco.MjSpec) -> mujoco.MjSpec:
        for group in (spec.keys, spec.actuators, spec.equalities, spec.tendons, spec.sensors):
            for element in list(group):
                spec.delete(element)
        for joint in list(spec.joints):
            if joint.name not in self.joint_names and joint.type != mujoco.mjtJoint.mjJNT_FREE:
                spec.delete(joint)
        return spec

    def _base_body(self, name: str) -> int:
        m = self.model
        if not name:
            return 1 if m.nbody > 1 else 0  # the description's root body
        bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        if bid < 0:
            raise ValueError(f"robot description {self.path} has no body {name!r} for the base frame")
        if any(m.jnt_bodyid[j] in self._ancestors(bid) for j in range(m.njnt)):
            raise ValueError(f"base frame {name!r} moves with a joint of the arm; name a body before the first joint")
        return bid

    def _ancestors(self, body: int) -> set[int]:
        out = set()
        while body > 0:
            out.add(body)
            body = int(self.model.body_parentid[body])
        return out

    def set_velocity_limits(self, velocity: Sequence[float]) -> None:
        """The joint velocity limits [n] (rad/s or m/s) the IK honours; every one positive, finite."""
        v = np.asarray(velocity, dtype=np.float64)
        if v.shape != (len(self.joint_names),) or not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError(f"velocity limits must be {len(self.joint_names)} positive numbers, got {v.tolist()}")
        self._velocity = v * (1 - 1e-6)  # 1e-6 tighter: a solver's round-off never ends a step past them

    # -- kinematics ----------------------------------------------------------------------------
    def _set(self, q: np.ndarray) -> None:
        self._data.qpos[self._qadr] = q
        mujoco.mj_kinematics(self.model, self._data)

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position [3] and rotation [3, 3] in the base frame for arm joints q [n]."""
        self._set(np.asarray(q, dtype=np.float64))
        pos = self._data.site_xpos[self._site_id]
        rot = self._data.site_xmat[self._site_id].reshape(3, 3)
        return self._R_base.T @ (pos - self._p_base), self._R_base.T @ rot

    def ik(self, pos: np.ndarray, rot: np.ndarray, q_init: np.ndarray, dt: float) -> IKResult:
        """Arm joints that bring the end effector to (pos [3], rot [3, 3]) in the base frame from
        q_init [n] within one step of `dt` s: inside the joint limits, no joint faster than its
        velocity limit (`set_velocity_limits` first). The best solution when the target is out
        of reach; its errors say how far off it is."""
        if self._velocity is None:
            raise RuntimeError("ArmKinematics.ik: call set_velocity_limits first")
        pos, rot = np.asarray(pos, dtype=np.float64), np.asarray(rot, dtype=np.float64)
        world_rot, world_pos = self._R_base @ rot, self._R_base @ pos + self._p_base
        self._task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(world_rot), world_pos))
        q0 = np.clip(np.asarray(q_init, dtype=np.float64), self.lower, self.upper)
        config = self._config
        qpos = config.q
        qpos[self._qadr] = q0
        config.update(qpos)
        budget = self._velocity * dt  # [n] how far each joint may move in this step
        n = 0
        for n in range(1, self.iterations + 1):
            err_p, err_r = self._errors(config, world_pos, world_rot)
            if err_p < _CONVERGED[0] and err_r < _CONVERGED[1]:
                n -= 1
                break
            # this iteration's velocity limit is what each joint has left of its v * dt, so the
            # whole step stays within v * dt per joint however many iterations it takes
            room = np.maximum(budget - np.abs(config.q[self._qadr] - q0), 0.0)
            if np.all(room <= 1e-9 * budget):
                break
            limits = [self._position_limit, mink.VelocityLimit(self.model, dict(zip(self.joint_names, room / dt)))]
            v = mink.solve_ik(config, [self._task], dt, "daqp", damping=self.damping, limits=limits)
            config.integrate_inplace(v, dt)
        q = config.q[self._qadr]
        err_p, err_r = self._errors(config, world_pos, world_rot)
        return IKResult(q=q, pos_error=err_p, rot_error=err_r, iterations=n)

    def _errors(self, config: mink.Configuration, pos: np.ndarray, rot: np.ndarray) -> tuple[float, float]:
        d = config.data
        return (float(np.linalg.norm(d.site_xpos[self._site_id] - pos)),
                rotation_angle(d.site_xmat[self._site_id].reshape(3, 3), rot))
