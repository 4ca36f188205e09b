"""Compose scene + robot + objects into one MjModel and index the parts the controller needs."""
from __future__ import annotations

import logging
from dataclasses import dataclass

import mujoco
import numpy as np

from .config import SimConfig
from .objects import OBJECTS, add_objects
from .types import ARM_JOINT_NAMES, FINGER_JOINT_NAMES, JOINT_NAMES

log = logging.getLogger(__name__)

# Wrist camera on top of the gripper body, looking along the approach (site x) axis and tilted
# 30 degrees towards the fingers, as on Bridge-style wrist mounts.
_WRIST_CAM_POS = (0.045, 0.0, 0.042)
_WRIST_TILT = np.deg2rad(30.0)
# Attached robot elements are named "robot/<name>" so they never clash with scene or object names.
ROBOT_PREFIX = "robot/"


@dataclass(frozen=True)
class RobotIndex:
    """Addresses into MjModel/MjData for the robot joints, actuators, IK site and objects."""

    joint_qpos: np.ndarray  # [8] qpos addresses in JOINT_NAMES order
    joint_dof: np.ndarray  # [8] dof addresses in JOINT_NAMES order
    arm_actuators: np.ndarray  # [6] actuator ids driving the arm joints
    arm_range: np.ndarray  # [6, 2] joint limits
    gripper_actuators: np.ndarray  # [k] actuator ids driving a finger joint
    gripper_closed: np.ndarray  # [k] ctrl for closed (0)
    gripper_open: np.ndarray  # [k] ctrl for open (1)
    site: int
    base_body: int
    robot_bodies: np.ndarray  # body ids of the robot subtree (for contact checks)
    home_qpos: np.ndarray  # [8] the robot's own home keyframe (or zeros), an IK seed
    object_bodies: dict[str, int]
    object_qpos: dict[str, int]  # free joint qpos address per object
    object_dof: dict[str, int]
    camera_ids: dict[str, int]  # "primary" (scene) and "wrist" (added on the gripper body)


def _find_body(spec: mujoco.MjSpec, name: str):
    for body in spec.bodies:
        if body.name == name or body.name.endswith("/" + name):
            return body
    raise ValueError(f"robot MJCF has no body named {name!r} (or '<prefix>/{name}') for the gripper site")


def _robot_home(robot_spec: mujoco.MjSpec) -> dict[str, float]:
    """Joint values of the robot file's first keyframe, by joint name (empty if it has none)."""
    model = robot_spec.copy().compile()
    if model.nkey == 0:
        return {}
    out = {}
    for name in JOINT_NAMES:
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid >= 0:
            out[name] = float(model.key_qpos[0, model.jnt_qposadr[jid]])
    return out


def _prepare_robot(cfg: SimConfig) -> tuple[mujoco.MjSpec, dict[str, float]]:
    robot = mujoco.MjSpec.from_file(cfg.robot_xml)
    home = _robot_home(robot)
    for key in list(robot.keys):  # the scene's qpos layout differs; the home pose is kept by name
        robot.delete(key)
    if not any(s.name == cfg.ee_site for s in robot.sites):
        _find_body(robot, cfg.ee_body).add_site(name=cfg.ee_site, pos=list(cfg.ee_offset), size=[0.005])
    for body in robot.bodies:
        if body.name != "world":
            body.gravcomp = 1.0  # gravity compensation on every robot link (MuJoCo passive force)
    gripper = _find_body(robot, cfg.ee_body)
    c, s = np.cos(_WRIST_TILT), np.sin(_WRIST_TILT)
    # xyaxes: camera x = -site y; camera y (image up) = site z tilted to x, so it looks along +x, down.
    cam = gripper.add_camera(name="wrist", pos=list(_WRIST_CAM_POS), fovy=75.0)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = [0.0, -1.0, 0.0, s, 0.0, c]
    return robot, home


def build_model(cfg: SimConfig) -> tuple[mujoco.MjModel, RobotIndex]:
    scene = mujoco.MjSpec.from_file(cfg.scene_xml)
    robot, home = _prepare_robot(cfg)
    mount = scene.frame("robot_mount")
    if mount is None:
        raise ValueError(f"scene {cfg.scene_xml} has no frame 'robot_mount' to attach the robot to")
    base = robot.worldbody.first_body()
    base_name = base.name  # read before attaching: attaching renames
    mount.attach_body(base, ROBOT_PREFIX, "")
    add_objects(scene, tuple(OBJECTS))
    try:
        model = scene.compile()
    except ValueError as err:
        raise ValueError(f"could not compile scene {cfg.scene_xml} with robot {cfg.robot_xml}: {err}") from err
    model.opt.timestep = cfg.physics_dt
    return model, _index(model, cfg, home, base_name)


def _index(model: mujoco.MjModel, cfg: SimConfig, home: dict[str, float], base_name: str) -> RobotIndex:
    def jid(name: str) -> int:
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, ROBOT_PREFIX + name)
        if i < 0:
            raise ValueError(f"robot MJCF {cfg.robot_xml} has no joint {name!r}; expected {JOINT_NAMES}")
        return i

    joints = [jid(n) for n in JOINT_NAMES]
    by_joint = {int(model.actuator_trnid[a, 0]): a for a in range(model.nu)
                if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT}
    missing = [n for n in ARM_JOINT_NAMES if jid(n) not in by_joint]
    if missing:
        raise ValueError(f"robot MJCF {cfg.robot_xml} has no joint actuator for {missing}")
    grip = [by_joint[jid(n)] for n in FINGER_JOINT_NAMES if jid(n) in by_joint]
    if not grip:
        raise ValueError(f"robot MJCF {cfg.robot_xml} has no actuator on {FINGER_JOINT_NAMES}")
    lo, hi = model.actuator_ctrlrange[grip, 0], model.actuator_ctrlrange[grip, 1]
    for a in grip:
        if not model.actuator_ctrllimited[a]:
            j = int(model.actuator_trnid[a, 0])
            lo[grip.index(a)], hi[grip.index(a)] = model.jnt_range[j]
    # the open end of a finger range is the one farther from the gripper centre line
    open_is_hi = np.abs(hi) >= np.abs(lo)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, ROBOT_PREFIX + cfg.ee_site)
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, ROBOT_PREFIX + base_name)
    if site < 0 or base < 0:
        raise ValueError(f"robot MJCF {cfg.robot_xml}: site {cfg.ee_site!r} or base body {base_name!r} not found")
    robot_bodies = np.array([b for b in range(model.nbody) if _is_descendant(model, b, base)])
    objects = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in OBJECTS}
    free = {n: model.body_jntadr[b] for n, b in objects.items()}
    home_q = np.array([home.get(n, 0.0) for n in JOINT_NAMES])
    home_q = np.clip(home_q, model.jnt_range[joints, 0], model.jnt_range[joints, 1])
    return RobotIndex(
        joint_qpos=model.jnt_qposadr[joints].copy(), joint_dof=model.jnt_dofadr[joints].copy(),
        arm_actuators=np.array([by_joint[j] for j in joints[:6]]),
        arm_range=model.jnt_range[joints[:6]].copy(), gripper_actuators=np.array(grip),
        gripper_closed=np.where(open_is_hi, lo, hi), gripper_open=np.where(open_is_hi, hi, lo),
        site=site, base_body=base, robot_bodies=robot_bodies, home_qpos=home_q, object_bodies=objects,
        object_qpos={n: int(model.jnt_qposadr[j]) for n, j in free.items()},
        object_dof={n: int(model.jnt_dofadr[j]) for n, j in free.items()},
        camera_ids={"primary": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "primary"),
                    "wrist": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, ROBOT_PREFIX + "wrist")},
    )


def _is_descendant(model: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = int(model.body_parentid[body])
    return root == 0
