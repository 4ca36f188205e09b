"""Scripted expert: pick-and-place waypoints per task, emitted as the same 7-D delta actions a policy
outputs (so its rollouts are training demonstrations). Uses privileged object poses from SimEnv."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .objects import OBJECTS
from .rotations import mat_to_rpy, mat_to_rotvec, quat_to_mat, rotvec_to_mat, top_down, wrap_angle
from .tasks import object_yaw
from .types import Observation

_CARRY_Z = 0.14  # site height while moving between objects: above every object's top
_TIP_BELOW_SITE = 0.011  # fingertips reach this far below the gripper site when pointing down
_MIN_GRASP_Z = 0.016
_POS_TOL, _YAW_TOL = 0.006, 0.05
# Where a collector may perturb the executed action (`perturbable`): the free-space moves, and the
# descents only while the site is this far above their goal, so the last steps before the fingers
# close or open are always the expert's own and its grasp and place stay as precise as unperturbed.
_FREE_PHASES = ("approach", "carry")
_DESCENT_PHASES = ("descend", "lower")
_PERTURB_CLEARANCE = 0.03


@dataclass
class _Phase:
    name: str
    pos: np.ndarray
    yaw: float
    gripper: float
    max_steps: int
    wait: int = 0  # extra steps to hold once reached (gripper motion, settling)


class ScriptedExpert:
    """Closed-loop waypoint follower: each step moves the measured site towards the phase's goal by
    at most the env's per-step limits; a phase ends when reached (or after its step budget)."""

    def __init__(self, env, max_step: float | None = None, max_rot: float | None = None) -> None:
        self.env = env
        self.max_step = max_step or 0.9 * env.cfg.max_delta_pos
        self.max_rot = max_rot or 0.9 * env.cfg.max_delta_rot
        self._phases: list[_Phase] = []
        self._i = 0
        self._count = 0
        self._held = 0

    def reset(self) -> None:
        """Plan from the current scene (call right after env.reset)."""
        env, task = self.env, self.env.task
        src, tgt = OBJECTS[task.source], OBJECTS[task.target]
        p_src, p_tgt = env.object_position(task.source), env.object_position(task.target)
        R_src = env.data.xmat[env.index.object_bodies[task.source]].reshape(3, 3)
        grasp_xy = p_src[:2] + R_src[:2, 0] * src.grasp_x
        yaw_now = finger_yaw(self._site_rot())
        # fingers close across elongated objects; the gripper is symmetric, so pick the yaw mod pi
        # that is nearest to the current one (yaw 0 at home)
        src_yaw = object_yaw(env.data, env.index, task.source)
        grasp_yaw = src_yaw if src.elongated else _face_yaw(src_yaw)
        grasp_yaw = _nearest_mod_pi(grasp_yaw, yaw_now)
        place_yaw = grasp_yaw
        if task.align_yaw:
            # turn the held object so its long axis runs along the target's long (x) axis
            tgt_yaw = object_yaw(env.data, env.index, task.target)
            place_yaw = _nearest_mod_pi(grasp_yaw + wrap_angle(tgt_yaw - src_yaw), grasp_yaw)
        grasp_z = max(p_src[2], _MIN_GRASP_Z)
        # the held object's bottom sits (grasp_z - object bottom) below the site; release just above
        hold_offset = grasp_z - (p_src[2] - src.half_height)
        top = p_tgt[2] + tgt.region[2]
        if task.relation == "in":
            place_z = top + hold_offset + 0.012
        else:
            place_z = top + hold_offset + 0.008
        above_src = np.array([*grasp_xy, max(_CARRY_Z, grasp_z + 0.06)])
        above_tgt = np.array([*p_tgt[:2], max(_CARRY_Z, place_z + 0.04)])
        self._phases = [
            _Phase("approach", above_src, grasp_yaw, 1.0, 14),
            _Phase("descend", np.array([*grasp_xy, grasp_z]), grasp_yaw, 1.0, 6, wait=1),
            _Phase("grasp", np.array([*grasp_xy, grasp_z]), grasp_yaw, 0.0, 1, wait=2),
            _Phase("lift", above_src, grasp_yaw, 0.0, 6),
            _Phase("carry", above_tgt, place_yaw, 0.0, 14),
            _Phase("lower", np.array([*p_tgt[:2], place_z]), place_yaw, 0.0, 6, wait=1),
            _Phase("release", np.array([*p_tgt[:2], place_z]), place_yaw, 1.0, 1, wait=1),
            _Phase("retreat", np.array([*p_tgt[:2], place_z + 0.08]), place_yaw, 1.0, 4),
            _Phase("idle", np.array([*p_tgt[:2], place_z + 0.08]), place_yaw, 1.0, 10 ** 6),
        ]
        self._i, self._count, self._held = 0, 0, 0

    @property
    def phase(self) -> str:
        return self._phases[self._i].name if self._phases else "unplanned"

    @property
    def perturbable(self) -> bool:
        """Whether the action of the last `act()` may be perturbed before it is executed without
        costing the episode: its phase is a free-space move, or a descent still well above its goal.
        The expert replans nothing; its next `act()` steers back from wherever the arm ended up,
        which is what makes perturbed rollouts recovery demonstrations (DART-style)."""
        if not self._phases:
            return False
        ph = self._phases[self._i]
        if ph.name in _FREE_PHASES:
            return True
        # the site where act() saw it: the env has not stepped since (its observation's ee_pose)
        site_z = self.env.data.site_xpos[self.env.index.site][2]
        return ph.name in _DESCENT_PHASES and site_z > ph.pos[2] + _PERTURB_CLEARANCE

    def _site_rot(self) -> np.ndarray:
        return self.env.data.site_xmat[self.env.index.site].reshape(3, 3)

    def act(self, obs: Observation) -> np.ndarray:
        if not self._phases:
            raise RuntimeError("ScriptedExpert.act called before reset()")
        ph = self._phases[self._i]
        pos, rot = obs.ee_pose[:3], quat_to_mat(obs.ee_pose[3:])
        err_p = ph.pos - pos
        err_r = mat_to_rotvec(top_down(ph.yaw) @ rot.T)
        reached = np.linalg.norm(err_p) < _POS_TOL and np.linalg.norm(err_r) < _YAW_TOL
        self._count += 1
        if reached or self._count > ph.max_steps:
            self._held += 1
            if self._held > ph.wait and self._i < len(self._phases) - 1:
                self._i, self._count, self._held = self._i + 1, 0, 0
                ph = self._phases[self._i]
                err_p = ph.pos - pos
                err_r = mat_to_rotvec(top_down(ph.yaw) @ rot.T)
        dpos = err_p * min(1.0, self.max_step / (np.abs(err_p).max() + 1e-12))
        rv = err_r * min(1.0, self.max_rot / (np.abs(err_r).max() + 1e-12))
        # the env applies R_delta = rpy_to_mat(drpy) on the left, in the base frame (= world here)
        drpy = mat_to_rpy(rotvec_to_mat(rv))
        return np.concatenate([dpos, drpy, [ph.gripper]])


def finger_yaw(site_rot: np.ndarray) -> float:
    """The yaw of a top-down gripper from its site rotation [3, 3]: top_down(yaw) has site y =
    (-sin yaw, cos yaw, 0), the axis the fingers close along."""
    return float(np.arctan2(-site_rot[0, 1], site_rot[1, 1]))


def grasp_yaw_error(env, site_rot: np.ndarray) -> float:
    """Signed yaw (rad) from the gripper's present yaw to the nearest yaw the expert would grasp the
    task's source at: modulo pi for elongated objects (the gripper is symmetric), modulo pi / 2 for
    cubes (either pair of faces). In [-pi / 2, pi / 2) or [-pi / 4, pi / 4)."""
    task = env.task
    period = 2.0 if OBJECTS[task.source].elongated else 4.0  # symmetries per turn
    diff = finger_yaw(site_rot) - object_yaw(env.data, env.index, task.source)
    return float(wrap_angle(period * diff) / period)


def _face_yaw(yaw: float) -> float:
    """Cubes: close the fingers on a pair of faces (the object yaw modulo 90 degrees)."""
    return float(((yaw + np.pi / 4) % (np.pi / 2)) - np.pi / 4)


def _nearest_mod_pi(yaw: float, ref: float) -> float:
    return ref + wrap_angle(2 * (yaw - ref)) / 2


def run_expert_episode(env, task: str, seed: int) -> tuple[bool, int]:
    """Roll the expert out for one episode; returns (success, steps)."""
    obs = env.reset(task, seed)
    expert = ScriptedExpert(env)
    expert.reset()
    done, success = False, False
    while not done:
        obs, success, done = env.step(expert.act(obs))
    return bool(success), env.step_count
