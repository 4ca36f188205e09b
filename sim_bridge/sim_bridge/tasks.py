"""The four Bridge-style tasks: instructions, seeded object placement with distractors, success checks."""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import mujoco
import numpy as np

from .model import RobotIndex
from .objects import OBJECTS
from .rotations import yaw_to_quat


@dataclass(frozen=True)
class TaskSpec:
    task_id: str
    instruction: str
    source: str  # the object to pick
    target: str  # where it goes
    relation: str  # "on" (rest on target's top region) | "in" (inside target's walls)
    align_yaw: bool = False  # the source must be turned to the target's long axis to fit


TASKS: MappingProxyType[str, TaskSpec] = MappingProxyType({t.task_id: t for t in (
    TaskSpec("spoon_on_towel", "put the spoon on the towel", "spoon", "towel", "on"),
    TaskSpec("carrot_on_plate", "put carrot on plate", "carrot", "plate", "on"),
    TaskSpec("stack_blocks", "stack the green block on the yellow block", "green_block", "yellow_block", "on"),
    TaskSpec("eggplant_in_basket", "put eggplant into yellow basket", "eggplant", "yellow_basket", "in",
             align_yaw=True),
)})

# Where objects may be placed: reachable with a top-down grasp, seen by the primary camera.
_X_RANGE, _Y_RANGE, _R_RANGE = (0.17, 0.44), (-0.24, 0.24), (0.18, 0.45)
_CLEARANCE = 0.012
# Unused objects are parked behind the robot below the table top, out of view, with collisions and
# gravity switched off, so they cost no contacts and cannot disturb the episode.
_PARK_X, _PARK_Z = -0.7, -0.4


def get_task(task_id: str) -> TaskSpec:
    if task_id not in TASKS:
        raise ValueError(f"unknown task {task_id!r}; choose from {sorted(TASKS)}")
    return TASKS[task_id]


@dataclass(frozen=True)
class Placement:
    active: tuple[str, ...]  # objects on the table, task objects first
    poses: dict[str, tuple[float, float, float, float]]  # name -> (x, y, z, yaw), every object


def sample_placement(task: TaskSpec, rng: np.random.Generator, num_distractors: int) -> Placement:
    """Task objects first (source and target well apart), then distractors from the other tasks;
    distractors that do not fit after a bounded number of tries are parked off the table."""
    others = [n for n in OBJECTS if n not in (task.source, task.target)]
    distractors = list(rng.permutation(others)[:num_distractors])
    placed: dict[str, tuple[float, float, float, float]] = {}
    for name in (task.target, task.source, *distractors):
        required = name in (task.source, task.target)
        pose = _sample_free_spot(name, placed, rng, tries=500 if required else 60)
        if pose is None and required:
            raise RuntimeError(f"could not place task object {name!r} for task {task.task_id!r}")
        if pose is not None:
            placed[name] = pose
    poses = dict(placed)
    for i, name in enumerate(n for n in OBJECTS if n not in placed):
        poses[name] = (_PARK_X, -0.6 + 0.25 * i, _PARK_Z, 0.0)
    return Placement(active=tuple(placed), poses=poses)


def _sample_free_spot(name: str, placed: dict, rng: np.random.Generator, tries: int):
    r_obj = OBJECTS[name].footprint
    for _ in range(tries):
        x, y = rng.uniform(*_X_RANGE), rng.uniform(*_Y_RANGE)
        if not _R_RANGE[0] <= np.hypot(x, y) <= _R_RANGE[1]:
            continue
        if all(np.hypot(x - px, y - py) >= r_obj + OBJECTS[o].footprint + _CLEARANCE
               for o, (px, py, _, _) in placed.items()):
            return (float(x), float(y), OBJECTS[name].rest_z + 0.001, float(rng.uniform(-np.pi, np.pi)))
    return None


def apply_placement(model: mujoco.MjModel, data: mujoco.MjData, index: RobotIndex, placement: Placement) -> None:
    """Write object poses into data and enable (active) or disable (parked) each object's physics."""
    for name, (x, y, z, yaw) in placement.poses.items():
        body, active = index.object_bodies[name], name in placement.active
        geoms = model.geom_bodyid == body
        model.geom_contype[geoms] = 1 if active else 0
        model.geom_conaffinity[geoms] = 1 if active else 0
        model.body_gravcomp[body] = 0.0 if active else 1.0
        adr, dof = index.object_qpos[name], index.object_dof[name]
        data.qpos[adr:adr + 3] = (x, y, z)
        data.qpos[adr + 3:adr + 7] = yaw_to_quat(yaw)
        data.qvel[dof:dof + 6] = 0.0


def object_pose(data: mujoco.MjData, index: RobotIndex, name: str) -> tuple[np.ndarray, np.ndarray]:
    b = index.object_bodies[name]
    return data.xpos[b].copy(), data.xmat[b].reshape(3, 3).copy()


def object_yaw(data: mujoco.MjData, index: RobotIndex, name: str) -> float:
    R = data.xmat[index.object_bodies[name]].reshape(3, 3)
    return float(np.arctan2(R[1, 0], R[0, 0]))


def touching(model: mujoco.MjModel, data: mujoco.MjData, body: int, others: set[int]) -> bool:
    for c in data.contact[:data.ncon]:
        b1, b2 = int(model.geom_bodyid[c.geom1]), int(model.geom_bodyid[c.geom2])
        if (b1 == body and b2 in others) or (b2 == body and b1 in others):
            return True
    return False


def placed_now(model: mujoco.MjModel, data: mujoco.MjData, index: RobotIndex, task: TaskSpec) -> bool:
    """Instantaneous success: source on/in the target region, released, nearly at rest."""
    src = OBJECTS[task.source]
    p_src, _ = object_pose(data, index, task.source)
    p_tgt, R_tgt = object_pose(data, index, task.target)
    local = R_tgt.T @ (p_src - p_tgt)
    hx, hy, top = OBJECTS[task.target].region
    if task.target == "plate":
        inside = np.hypot(local[0], local[1]) <= hx
    else:
        inside = abs(local[0]) <= hx and abs(local[1]) <= hy
    if task.relation == "on":
        height_ok = top - 0.005 <= local[2] - src.half_height <= top + 0.012
        supported = touching(model, data, index.object_bodies[task.source], {index.object_bodies[task.target]})
    else:
        height_ok = local[2] - src.half_height <= top
        supported = True
    if not (inside and height_ok and supported):
        return False
    released = not touching(model, data, index.object_bodies[task.source], set(index.robot_bodies.tolist()))
    dof = index.object_dof[task.source]
    still = np.linalg.norm(data.qvel[dof:dof + 3]) < 0.05
    return released and still

