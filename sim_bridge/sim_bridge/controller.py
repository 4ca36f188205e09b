"""Arm control: damped least-squares IK on the gripper site, BridgeV2 7-D delta actions and
joint-position actions turned into joint targets for the position actuators.

With a `SafetyFilter` (sim_node passes its own; the in-process env has none) the end-effector
target is clamped into the workspace box by the filter, which counts it, and the joint targets
go through its joint-limit and velocity clamp against the previous commanded joints.
"""
from __future__ import annotations

import mujoco
import numpy as np

from mix3d_core.robot.safety import SafetyFilter

from .config import SimConfig
from .model import RobotIndex
from .rotations import mat_to_rotvec, rpy_to_mat

_ROT_WEIGHT = 0.5  # metres per radian: how much orientation error counts against position error


class ArmController:
    """Holds the commanded joint targets and turns actions into new ones.

    Deltas are applied to the *commanded* pose (forward kinematics of the current joint targets),
    so a zero action holds still and small deltas compose without drift; IK results are clamped to
    joint limits, so the commanded pose never winds up beyond what the arm can reach.
    """

    def __init__(self, model: mujoco.MjModel, index: RobotIndex, cfg: SimConfig) -> None:
        self._model, self._idx, self._cfg = model, index, cfg
        self._scratch = mujoco.MjData(model)  # IK works on its own data, never on the live state
        self._arm_q = index.joint_qpos[:6]
        self._arm_dof = index.joint_dof[:6]
        self._lo, self._hi = index.arm_range[:, 0], index.arm_range[:, 1]
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self.q_cmd = index.home_qpos[:6].copy()
        self.gripper_cmd = 1.0

    # kinematics -------------------------------------------------------------------------------
    def fk(self, q_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gripper-site position [3] and rotation [3, 3] in the world frame for arm joints q_arm [6]."""
        d = self._scratch
        d.qpos[self._arm_q] = q_arm
        mujoco.mj_kinematics(self._model, d)
        return d.site_xpos[self._idx.site].copy(), d.site_xmat[self._idx.site].reshape(3, 3).copy()

    def ik(self, pos: np.ndarray, rot: np.ndarray, q_init: np.ndarray) -> np.ndarray:
        """Joint targets [6] that bring the site to (pos, rot), by damped least squares from q_init."""
        m, d, site = self._model, self._scratch, self._idx.site
        q = np.clip(np.asarray(q_init, dtype=np.float64).copy(), self._lo, self._hi)
        lam2 = self._cfg.ik_damping ** 2
        for _ in range(self._cfg.ik_iterations):
            d.qpos[self._arm_q] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            err_p = pos - d.site_xpos[site]
            err_r = mat_to_rotvec(rot @ d.site_xmat[site].reshape(3, 3).T)
            if np.linalg.norm(err_p) < 2e-4 and np.linalg.norm(err_r) < 2e-3:
                break
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, site)
            J = np.vstack([self._jacp[:, self._arm_dof], _ROT_WEIGHT * self._jacr[:, self._arm_dof]])  # [6, 6]
            e = np.concatenate([err_p, _ROT_WEIGHT * err_r])  # [6]
            dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), e)
            scale = min(1.0, 0.5 / (np.abs(dq).max() + 1e-12))  # keep each iteration in the linear regime
            q = np.clip(q + scale * dq, self._lo, self._hi)
        return q

    def base_frame(self, data: mujoco.MjData) -> np.ndarray:
        """Rotation [3, 3] of the robot base in the world (deltas are given in the base frame)."""
        return data.xmat[self._idx.base_body].reshape(3, 3)

    # actions ----------------------------------------------------------------------------------
    def ee_delta_targets(self, data: mujoco.MjData, action: np.ndarray,
                         safety: SafetyFilter | None = None) -> tuple[np.ndarray, float]:
        """7-D [dx, dy, dz, droll, dpitch, dyaw, gripper] -> arm joint targets [6], gripper in [0, 1]."""
        cfg = self._cfg
        R_base = self.base_frame(data)
        dpos = R_base @ np.clip(action[:3], -cfg.max_delta_pos, cfg.max_delta_pos)
        drot = np.clip(action[3:6], -cfg.max_delta_rot, cfg.max_delta_rot)
        pos, rot = self.fk(self.q_cmd)
        # the box is in the base frame (SAFETY_PARAMS): clamp there and come back to the world
        base_pos = data.xpos[self._idx.base_body]
        target_base = R_base.T @ (pos + dpos - base_pos)
        target_base = (safety.clamp_workspace(target_base) if safety is not None
                       else np.clip(target_base, cfg.workspace_min, cfg.workspace_max))
        target_pos = R_base @ target_base + base_pos
        target_rot = R_base @ rpy_to_mat(drot) @ R_base.T @ rot
        return self._safe(self.ik(target_pos, target_rot, self.q_cmd), safety), float(np.clip(action[6], 0.0, 1.0))

    def joint_targets(self, action: np.ndarray, safety: SafetyFilter | None = None) -> tuple[np.ndarray, float]:
        """7-D [6 arm joint positions, gripper] -> clamped arm targets [6], gripper in [0, 1]."""
        return self._safe(action[:6], safety), float(np.clip(action[6], 0.0, 1.0))

    def _safe(self, q: np.ndarray, safety: SafetyFilter | None) -> np.ndarray:
        """Joint targets clamped to the joint limits; with a safety layer, by it (counted), and
        also to its velocity limit per control period against the commanded joints."""
        if safety is None:
            return self.clamp_arm(q)
        return safety.clamp_joints(q, self.q_cmd, self._cfg.control_dt, self._lo, self._hi)

    def clamp_arm(self, q: np.ndarray) -> np.ndarray:
        """Arm joint values [..., 6] clamped to the joint limits."""
        return np.clip(q, self._lo, self._hi)

    def gripper_ctrl(self, g: float) -> np.ndarray:
        return self._idx.gripper_closed + g * (self._idx.gripper_open - self._idx.gripper_closed)

    def gripper_fraction(self, ctrl: np.ndarray) -> float:
        """Finger actuator targets [k] -> the gripper command in [0, 1] (0 closed, 1 open)."""
        closed, opened = self._idx.gripper_closed, self._idx.gripper_open
        return float(np.clip(np.mean((np.asarray(ctrl) - closed) / (opened - closed)), 0.0, 1.0))

    def clamp_fingers(self, ctrl: np.ndarray) -> np.ndarray:
        """Finger actuator targets [..., k] clamped to the range between closed and open."""
        closed, opened = self._idx.gripper_closed, self._idx.gripper_open
        return np.clip(ctrl, np.minimum(closed, opened), np.maximum(closed, opened))

    def write_ctrl(self, data: mujoco.MjData, q_arm: np.ndarray, gripper: float) -> None:
        self.write_joint_ctrl(data, q_arm, self.gripper_ctrl(gripper))

    def write_joint_ctrl(self, data: mujoco.MjData, q_arm: np.ndarray, fingers: np.ndarray) -> None:
        """Position-actuator targets: arm joints [6] and finger joints [k] (the gripper actuators)."""
        data.ctrl[self._idx.arm_actuators] = q_arm
        data.ctrl[self._idx.gripper_actuators] = fingers
