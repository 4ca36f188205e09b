"""SimEnv: the plain-Python simulated robot (reset(task, seed) -> Observation; step(action) -> StepResult).

It implements mix3d_core's environment protocols (`mix3d_core.envs.Environment` and, with the
privileged scene state below, `SceneEnvironment`) structurally; `sim_bridge.backend` registers it.
"""
from __future__ import annotations

import logging

import mujoco
import numpy as np

from mix3d_core.robot.safety import SafetyFilter

from .cameras import OBJECT_LABELS, CameraRig
from .config import SimConfig
from .controller import ArmController
from .model import ROBOT_PREFIX, build_model
from .objects import OBJECTS
from .rotations import mat_to_quat, top_down
from .tasks import TaskSpec, apply_placement, get_task, placed_now, sample_placement
from .types import JOINT_NAMES, Observation, StepResult

log = logging.getLogger(__name__)


class SimEnv:
    """A WidowX-like arm on a table with Bridge-style tasks. All state lives on the instance.

    `step` takes the 7-D BridgeV2 action (or, with control_mode="joint_pos", 6 arm joint positions
    + gripper), runs `cfg.substeps` physics steps while ramping the joint targets, and reports
    success once the task's placement check has held for `success_hold_steps` control steps.
    `follow` instead takes a joint target for every physics step (a trajectory controller's).

    `safety` (sim_node's `SafetyFilter`; None in-process, where the limits are the config's
    clips) clamps the workspace target and the joint targets of `step`, and counts each clamp.
    """

    def __init__(self, config: SimConfig | None = None, safety: SafetyFilter | None = None) -> None:
        self.cfg = config or SimConfig()
        self.safety = safety
        self.model, self.index = build_model(self.cfg)
        self.data = mujoco.MjData(self.model)
        self.controller = ArmController(self.model, self.index, self.cfg)
        self._cams = (CameraRig(self.model, self.index.camera_ids, self.cfg.cameras, self.cfg.image_width,
                                self.cfg.image_height, depth=self.cfg.render_depth, shadows=self.cfg.shadows)
                      if self.cfg.render else None)
        self._home_q = self._solve_home()
        self.task: TaskSpec = get_task(self.cfg.default_task)
        self.seed = 0
        self.active_objects: tuple[str, ...] = ()
        self.step_count = 0
        self._hold = 0
        self.success = False
        self.done = False

    # RobotInterface ---------------------------------------------------------------------------
    @property
    def joint_names(self) -> list[str]:
        return list(JOINT_NAMES)

    @property
    def instruction(self) -> str:
        return self.task.instruction

    @property
    def gripper_joint_names(self) -> list[str]:
        """The finger joints the gripper actuators drive, in actuator order (`follow`'s fingers)."""
        joints = self.model.actuator_trnid[self.index.gripper_actuators, 0]
        return [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_JOINT, int(j)).removeprefix(ROBOT_PREFIX)
                for j in joints]

    def reset(self, task: str | None = None, seed: int = 0) -> Observation:
        if task is not None:
            self.task = get_task(task)
        self.seed = int(seed)
        rng = np.random.default_rng(self.seed)
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self.index.joint_qpos[:6]] = self._home_q
        open_q = self.index.gripper_open
        d.qpos[self.index.joint_qpos[6]] = open_q[0]
        d.qpos[self.index.joint_qpos[7]] = -open_q[0] if len(open_q) == 1 else open_q[1]
        placement = sample_placement(self.task, rng, self.cfg.num_distractors)
        apply_placement(m, d, self.index, placement)
        self.active_objects = placement.active
        self.controller.q_cmd = self._home_q.copy()
        self.controller.gripper_cmd = 1.0
        self.controller.write_ctrl(d, self._home_q, 1.0)
        mujoco.mj_forward(m, d)
        for _ in range(self.cfg.settle_steps):
            mujoco.mj_step(m, d)
        d.time = 0.0
        self.step_count, self._hold, self.success, self.done = 0, 0, False, False
        return self.observe()

    def step(self, action: np.ndarray) -> StepResult:
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (7,) or not np.all(np.isfinite(action)):
            raise ValueError(f"SimEnv.step: action must be 7 finite numbers, got shape {action.shape}: {action}")
        if self.cfg.control_mode == "ee_delta":
            q_target, grip = self.controller.ee_delta_targets(self.data, action, self.safety)
        else:
            q_target, grip = self.controller.joint_targets(action, self.safety)
        return self._advance(q_target, grip)

    def follow(self, arm: np.ndarray, fingers: np.ndarray) -> StepResult:
        """One control period with a target per physics step: arm joints [substeps, 6] and finger
        joints [substeps, k] (the gripper actuators' joints), each clamped to its range."""
        n, k = self.cfg.substeps, len(self.index.gripper_actuators)
        arm, fingers = np.asarray(arm, dtype=np.float64), np.asarray(fingers, dtype=np.float64)
        if arm.shape != (n, 6) or fingers.shape != (n, k) or not (np.all(np.isfinite(arm))
                                                                   and np.all(np.isfinite(fingers))):
            raise ValueError(f"SimEnv.follow: targets must be finite [{n}, 6] and [{n}, {k}], got "
                             f"{arm.shape} and {fingers.shape}")
        self._track(self.controller.clamp_arm(arm), self.controller.clamp_fingers(fingers))
        return self._finish_step()

    def hold(self, gripper: float | None = None) -> StepResult:
        """One control period keeping the commanded joint positions: what the robot side does when
        no action arrives. (A zero end-effector delta is not quite that: it re-solves IK from the
        commanded pose, which moves the arm wherever that pose is clipped or IK is inexact.)"""
        grip = self.controller.gripper_cmd if gripper is None else float(np.clip(gripper, 0.0, 1.0))
        return self._advance(self.controller.q_cmd.copy(), grip)

    def _advance(self, q_target: np.ndarray, grip: float) -> StepResult:
        self._run(q_target, grip)
        return self._finish_step()

    def _finish_step(self) -> StepResult:
        self.step_count += 1
        self._hold = self._hold + 1 if placed_now(self.model, self.data, self.index, self.task) else 0
        self.success = self._hold >= self.cfg.success_hold_steps
        self.done = self.step_count >= self.cfg.max_steps or (self.success and self.cfg.terminate_on_success)
        return StepResult(self.observe(), self.success, self.done)

    def close(self) -> None:
        if self._cams is not None:
            self._cams.close()
            self._cams = None

    # internals --------------------------------------------------------------------------------
    def _run(self, q_target: np.ndarray, grip: float) -> None:
        """Ramp the joint targets over the first part of the control period, then hold and settle."""
        q_start = self.controller.q_cmd.copy()
        n = self.cfg.substeps
        ramp = max(1, int(round(self.cfg.interp_fraction * n)))
        a = np.minimum(1.0, (np.arange(n) + 1) / ramp)[:, None]  # [n, 1]
        self._track(q_start + a * (q_target - q_start), np.tile(self.controller.gripper_ctrl(grip), (n, 1)))
        self.controller.q_cmd = q_target.copy()  # exactly the target, not the ramp's last float
        self.controller.gripper_cmd = grip

    def _track(self, arm: np.ndarray, fingers: np.ndarray) -> None:
        """One physics step per row of arm [n, 6] and finger [n, k] actuator targets."""
        for q, f in zip(arm, fingers):
            self.controller.write_joint_ctrl(self.data, q, f)
            mujoco.mj_step(self.model, self.data)
        self.controller.q_cmd = arm[-1].copy()
        self.controller.gripper_cmd = self.controller.gripper_fraction(fingers[-1])

    def _solve_home(self) -> np.ndarray:
        """Home = a top-down pose above the table, by IK from the robot file's home keyframe or,
        if that converges worse, from an elbow-up reaching pose (upper arm up, wrist pitched down)."""
        mujoco.mj_kinematics(self.model, self.data)
        R_base = self.controller.base_frame(self.data)
        pos = self.data.xpos[self.index.base_body] + R_base @ np.asarray(self.cfg.home_ee_pos)
        rot = R_base @ top_down(0.0)
        best, best_err = None, np.inf
        for seed in (self.index.home_qpos[:6], np.array([0.0, 0.0, 0.0, 0.0, np.pi / 2, 0.0])):
            q = seed
            for _ in range(4):  # a few restarts of the bounded-iteration solver
                q = self.controller.ik(pos, rot, q)
            p, R = self.controller.fk(q)
            err = np.linalg.norm(p - pos) + 0.1 * np.linalg.norm(R - rot)
            if err < best_err:
                best, best_err = q, err
        if best_err > 5e-3:
            log.warning("home pose %s reached only to %.4f (position + 0.1 * rotation error)", pos, best_err)
        return best

    def render(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        if self._cams is None:
            return {}, {}
        return self._cams.render(self.data)

    def observe(self) -> Observation:
        d, idx = self.data, self.index
        images, depth = self.render()
        cameras = self._cams.camera_models(d) if self._cams is not None else {}
        site_rot = d.site_xmat[idx.site].reshape(3, 3)
        ee = np.concatenate([d.site_xpos[idx.site], mat_to_quat(site_rot)])
        return Observation(
            images=images, depth=depth, cameras=cameras, joint_names=list(JOINT_NAMES),
            joint_positions=d.qpos[idx.joint_qpos].copy(), joint_velocities=d.qvel[idx.joint_dof].copy(),
            ee_pose=ee, time=float(d.time), step=self.step_count,
            extras={"task": self.task.task_id, "instruction": self.task.instruction, "seed": self.seed},
        )

    # privileged state for the scripted expert and tests -----------------------------------------
    def object_position(self, name: str) -> np.ndarray:
        return self.data.xpos[self.index.object_bodies[name]].copy()

    @property
    def object_labels(self) -> tuple[str, ...]:
        """Every object the scene can hold, in segmentation-label order (label i + 1 = entry i)."""
        return OBJECT_LABELS

    @property
    def motion_limits(self) -> np.ndarray:
        """[6] per-step limits of the action's motion part: 3 x max_delta_pos, 3 x max_delta_rot."""
        return np.array([self.cfg.max_delta_pos] * 3 + [self.cfg.max_delta_rot] * 3)

    def object_positions(self) -> np.ndarray:
        """float32 [O, 3] world positions in `object_labels` order; NaN for objects parked off the table."""
        return np.array([self.object_position(n) if n in self.active_objects else np.full(3, np.nan)
                         for n in OBJECT_LABELS], np.float32)

    def task_objects(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions [3] of the current task's source object and target."""
        return self.object_position(self.task.source), self.object_position(self.task.target)

    def scripted_expert(self):
        """A `ScriptedExpert` driving this env (call its reset() after each env reset)."""
        from .expert import ScriptedExpert

        return ScriptedExpert(self)

    def scene_renderer(self, cameras, size: int) -> "SceneRenderer":
        """RGB, depth, camera models and object labels of `cameras` at `size` px, rendered on demand
        from a rig of its own (the env's own cameras may be off)."""
        return SceneRenderer(self, tuple(cameras), size)

    def table_objects_ok(self) -> bool:
        """True while every object on the table is above the table top and every parked one is parked."""
        for name in OBJECTS:
            z = self.object_position(name)[2]
            if name in self.active_objects and z < -0.005:
                return False
            if name not in self.active_objects and z < -0.45:
                return False
        return True

    def warnings(self) -> dict[str, int]:
        return {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(self.data.warning) if w.number}


class SceneRenderer:
    """`mix3d_core.envs.SceneRenderer` for a SimEnv: renders the env's current instant."""

    def __init__(self, env: SimEnv, cameras: tuple[str, ...], size: int) -> None:
        self._env = env
        self._rig = CameraRig(env.model, env.index.camera_ids, cameras, size, size, depth=True,
                              shadows=env.cfg.shadows, segmentation=True)

    def render(self) -> tuple[dict, dict, dict, dict]:
        data = self._env.data
        images, depth = self._rig.render(data)
        return images, depth, self._rig.camera_models(data), self._rig.render_segmentation(data)

    def close(self) -> None:
        self._rig.close()
