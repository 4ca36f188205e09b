"""sim_node: SimEnv behind the robot boundary (docs/architecture.md, "Robot boundary contract").

Publishes /camera/<name>/image_raw + camera_info, /joint_states, /clock (sim time), /mix3d/episode
and /mix3d/instruction; executes /mix3d/action_chunk through a ChunkExecutor (replace, drop stale,
watchdog -> hold) and publishes on /mix3d/executed_action what it executed in every control tick of
an episode (a one-point JointTrajectory stamped with the observation the tick followed; frame_id
"hold" when it held for lack of a chunk): that, not the chunks, is the action a bag trains on.
Services ~/reset and ~/status. All stamps are on the sim clock, which is monotonic across episodes.
Every message is the contract codec's, sent as raw CDR (`wire.SimWire`). Started with no arguments it resets the default task and publishes.

`lockstep` (evaluation): the sim steps only while it executes a chunk. After a reset, and after the
first `execute_steps` control steps of a chunk, the clock stops and the newest observation waits
(re-published every `resend_period` wall seconds) for a chunk stamped with exactly that
observation; chunks computed from older observations are dropped as stale. An episode then runs
the same actions whatever the policy's latency: open-loop execution of k steps per plan, as the
in-process evaluator does. The watchdog is off there, since the clock runs only while executing.
A lockstep node publishes nothing before its first ~/reset: the task runner starts every episode.
"""
from __future__ import annotations

import queue
import sys
import threading
import time
import uuid

import numpy as np
import rclpy
from mix3d_msgs.srv import GetEpisodeStatus, ResetEpisode
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from mix3d_core import contract
from mix3d_ros.spin import spin_until_shutdown

from ..chunk_executor import ActionChunk, ChunkExecutor
from ..config import SimConfig
from ..env import SimEnv
from .params import SIM_PARAMS
from .wire import SimWire, chunk_from_msg


class SimNode(Node):
    def __init__(self, *, context=None, **overrides) -> None:
        """`overrides` replace parameter defaults (tests, benchmarks); --ros-args still win."""
        unknown = set(overrides) - set(SIM_PARAMS)
        if unknown:
            raise ValueError(f"SimNode: unknown parameters {sorted(unknown)}; known: {sorted(SIM_PARAMS)}")
        super().__init__("sim_node", context=context)
        p = {}
        for name, (default, desc) in SIM_PARAMS.items():
            self.declare_parameter(name, overrides.get(name, default), ParameterDescriptor(description=desc))
            p[name] = self.get_parameter(name).value
        size = int(p["image_size"])
        extra = {"robot_xml": p["robot_xml"]} if p["robot_xml"] else {}
        self.cfg = SimConfig(image_width=size, image_height=size, render_depth=False, control_mode=p["control_mode"],
                             max_steps=int(p["max_steps"]), default_task=p["task"], **extra)
        self.rtf = float(p["real_time_factor"])
        self.lockstep, self.execute_steps = bool(p["lockstep"]), int(p["execute_steps"])
        self.resend_period = float(p["resend_period"])
        if self.execute_steps < 0 or self.resend_period <= 0:
            raise ValueError(f"SimNode: execute_steps must be >= 0 and resend_period > 0, got "
                             f"{self.execute_steps} and {self.resend_period}")
        self._last_obs, self._last_publish = None, 0.0
        if int(p["max_blind_steps"]) < 0:
            raise ValueError(f"SimNode: max_blind_steps must be >= 0, got {p['max_blind_steps']}")
        self._cause_loggers: dict = {}
        watchdog = float("inf") if self.lockstep else float(p["watchdog_timeout"])  # lockstep: clock stops
        self.chunk_executor = ChunkExecutor(self.cfg.control_dt, stale_threshold=float(p["stale_threshold"]),
                                            watchdog_timeout=watchdog,
                                            delta_dims=6 if self.cfg.control_mode == "ee_delta" else 0,
                                            max_blind_steps=0 if self.lockstep else int(p["max_blind_steps"]),
                                            warn=self._warn)
        self.action_names = contract.action_names(self.cfg.control_mode)
        self._lock = threading.RLock()
        self._time_offset = 0.0  # sim clock = offset + env time, so the clock never runs backwards
        self.newest_obs_stamp = 0.0
        self.episode_id, self.episode_done, self.episode_success = "", False, False
        self.wire = SimWire(self, self.cfg.cameras, self._on_chunk, self._on_bad_chunk)
        self.create_service(ResetEpisode, "~/reset", self._on_reset)
        self.create_service(GetEpisodeStatus, "~/status", self._on_status)
        # The sim thread owns the env: its OpenGL context is current in the thread that made it.
        self.env: SimEnv | None = None
        self._resets: queue.Queue = queue.Queue()
        self._running = False  # ticking (start/stop)
        self._alive = True  # thread exists
        self._ready = threading.Event()
        self._init_error: BaseException | None = None
        self._thread = threading.Thread(target=self._thread_main, args=(p["task"], int(p["seed"])),
                                        name="sim_loop", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._init_error is not None:
            # a bad parameter (unknown task, robot model) is bad input: ValueError, exit status 2
            kind = ValueError if isinstance(self._init_error, (ValueError, KeyError, OSError)) else RuntimeError
            raise kind(f"sim_node could not start the simulation: {self._init_error}") from self._init_error

    def _warn(self, cause: str, message: str, error: bool = False) -> None:
        """ROS log, throttled per cause: rclpy throttles per logger and call site, so each cause
        gets its own child logger and a flood of one cause cannot hide another."""
        logger = self._cause_loggers.get(cause)
        if logger is None:
            logger = self._cause_loggers[cause] = self.get_logger().get_child(cause)
        if error:
            logger.error(message, throttle_duration_sec=2.0)
        else:
            logger.warning(message, throttle_duration_sec=2.0)

    # episode control --------------------------------------------------------------------------
    @property
    def sim_time(self) -> float:
        return self._time_offset + float(self.env.data.time)

    def reset_episode(self, task: str | None, seed: int, timeout: float = 60.0) -> str:
        """Reset to (task, seed) in the sim thread and wait for it; returns the new episode id."""
        if threading.current_thread() is self._thread:
            return self._do_reset(task, seed)
        done = threading.Event()
        box: dict = {}
        self._resets.put((task, seed, done, box))
        if not done.wait(timeout):
            raise RuntimeError(f"reset to {task!r} seed {seed} did not complete within {timeout} s")
        if "error" in box:
            raise box["error"]
        return box["episode_id"]

    def _serve_resets(self) -> bool:
        """Run the queued resets; True if there was one."""
        served = False
        while True:
            try:
                task, seed, done, box = self._resets.get_nowait()
            except queue.Empty:
                return served
            served = True
            try:
                box["episode_id"] = self._do_reset(task, seed)
            except (ValueError, RuntimeError) as err:
                box["error"] = err
            done.set()

    def _do_reset(self, task: str | None, seed: int) -> str:
        with self._lock:
            self._time_offset = self.sim_time + self.cfg.control_dt
            obs = self.env.reset(task or None, seed)
            self.chunk_executor.clear()
            self._hold_gripper = 1.0
            self.episode_id = uuid.uuid4().hex[:12]
            self.episode_done, self.episode_success = False, False
            # the instruction goes first, so a policy planning on the reset observation has it
            self.wire.instruction(self.env.instruction)
            self._publish_obs(obs)
            self._event(contract.EVENT_START)
            self.get_logger().info(f"episode {self.episode_id}: {self.env.task.task_id} seed {seed}")
            return self.episode_id

    def _event(self, kind: int) -> None:
        self.wire.event(kind, self.newest_obs_stamp, episode_id=self.episode_id, task=self.env.task.task_id,
                        instruction=self.env.instruction, seed=self.env.seed, success=self.episode_success,
                        steps=self.env.step_count)

    def tick(self) -> None:
        """One control period: pick the action (chunk or hold), step physics, publish."""
        with self._lock:
            followed, in_episode = self.newest_obs_stamp, not self.episode_done
            action = None if self.episode_done else self.chunk_executor.next_action(self.sim_time)
            if action is None:  # no fresh chunk: hold the commanded joints and the gripper
                executed = np.r_[np.zeros(6) if self.cfg.control_mode == "ee_delta" else self.env.controller.q_cmd,
                                 self._hold_gripper]
                obs, success, done = self.env.hold(self._hold_gripper)
            else:
                self._hold_gripper = float(action[6])
                executed = action
                obs, success, done = self.env.step(action)
            if in_episode:
                self.wire.executed(executed, followed, hold=action is None, dt=self.cfg.control_dt,
                                   names=self.action_names)
            if not self.episode_done and done:
                self.episode_done, self.episode_success = True, bool(success)
                self._publish_obs(obs)
                self._event(contract.EVENT_END)
                self._publish_stats()
            else:
                self._publish_obs(obs)

    def _publish_obs(self, obs) -> None:
        self._last_obs, self._last_publish = obs, time.monotonic()
        self.newest_obs_stamp = self.sim_time
        self.wire.observation(obs, self.newest_obs_stamp)

    def _publish_stats(self) -> None:
        self.wire.stats(self.chunk_executor.stats)

    # ROS callbacks ----------------------------------------------------------------------------
    def _on_chunk(self, msg) -> None:
        """A JointTrajectory (the codec's rosbags message) on the action-chunk topic."""
        with self._lock:
            try:
                chunk = chunk_from_msg(msg, self.action_names, self.cfg.control_dt)
            except ValueError as err:
                self.chunk_executor.stats.rejected += 1
                self._warn("rejected_chunk", f"rejected action chunk: {err}", error=True)
            else:
                if self.lockstep:
                    chunk = self._lockstep_chunk(chunk)
                if chunk is not None:
                    self.chunk_executor.submit(chunk, self.sim_time, self.newest_obs_stamp)
            self._publish_stats()

    def _on_bad_chunk(self, err: Exception, _raw: bytes) -> None:
        """Bytes on the action-chunk topic that do not parse: counted and logged as a rejected chunk."""
        with self._lock:
            self.chunk_executor.stats.rejected += 1
            self._warn("rejected_chunk", f"rejected unparsable action chunk: {err}", error=True)
            self._publish_stats()

    def _lockstep_chunk(self, chunk):
        """The part of `chunk` lockstep executes, or None (counted stale) when it is not awaited."""
        if self.episode_done or self.chunk_executor.active or abs(chunk.stamp - self.newest_obs_stamp) > 1e-6:
            self.chunk_executor.stats.dropped_stale += 1
            return None
        if self.execute_steps:
            n = int(np.ceil(self.execute_steps * self.cfg.control_dt / chunk.dt - 1e-9))
            chunk = ActionChunk(chunk.stamp, chunk.dt, chunk.actions[:n])
        return chunk

    def _lockstep_waiting(self) -> bool:
        """Lockstep and nothing to execute: keep the clock stopped (re-publishing the observation)."""
        if not self.lockstep:
            return False
        with self._lock:
            if self.chunk_executor.active and not self.episode_done:
                return False
            if not self.episode_done and self._last_obs is not None and \
                    time.monotonic() - self._last_publish > self.resend_period:
                self._publish_obs(self._last_obs)
        return True

    def _on_reset(self, req: ResetEpisode.Request, res: ResetEpisode.Response) -> ResetEpisode.Response:
        try:
            res.episode_id = self.reset_episode(req.task or None, int(req.seed))
            res.success, res.message, res.instruction = True, "ok", self.env.instruction
        except (ValueError, RuntimeError) as err:
            res.success, res.message = False, str(err)
        return res

    def _on_status(self, _req, res: GetEpisodeStatus.Response) -> GetEpisodeStatus.Response:
        with self._lock:
            res.episode_id, res.task, res.instruction = self.episode_id, self.env.task.task_id, self.env.instruction
            res.seed, res.steps = self.env.seed, self.env.step_count
            res.done, res.success = self.episode_done, self.episode_success
        return res

    # sim loop ---------------------------------------------------------------------------------
    def start(self) -> None:
        """Begin stepping (a new node publishes its reset observation and waits until started)."""
        self._running = True

    def stop(self) -> None:
        self._running = False

    def _thread_main(self, task: str, seed: int) -> None:
        try:
            self.env = SimEnv(self.cfg)
            if self.lockstep:  # the task runner starts every episode: nothing runs before ~/reset
                self.env.reset(task or None, seed)
                self.episode_done = True
            else:
                self._do_reset(task, seed)
        except BaseException as err:  # reported to the constructor, which raises it
            self._init_error = err
            self._ready.set()
            return
        self._ready.set()
        wall0, sim0 = time.monotonic(), self.sim_time
        try:
            while self._alive and rclpy.ok(context=self.context):
                if self._serve_resets() and self._running and not self.lockstep and self.rtf > 0:
                    # the reset observation stands one control period, as every other one does:
                    # ticking at once would put the first executed action on the wire next to the
                    # START event, where a recorder can receive it first and file it in the old bag
                    time.sleep(self.cfg.control_dt / self.rtf)
                    wall0, sim0 = time.monotonic(), self.sim_time
                if not self._running or self._lockstep_waiting():
                    time.sleep(0.002 if self._running else 0.005)
                    wall0, sim0 = time.monotonic(), self.sim_time
                    continue
                try:
                    self.tick()
                except Exception:
                    if not rclpy.ok(context=self.context):  # shut down (e.g. SIGINT) mid-publish
                        break
                    raise
                if self.rtf > 0:  # pace: sim time advanced / rtf must not outrun the wall clock
                    ahead = (self.sim_time - sim0) / self.rtf - (time.monotonic() - wall0)
                    if ahead > 0:
                        time.sleep(ahead)
                    elif ahead < -1.0:  # fell behind (slow machine): re-anchor instead of bursting
                        wall0, sim0 = time.monotonic(), self.sim_time
        finally:
            self.env.close()

    def destroy_node(self) -> None:
        self._running, self._alive = False, False
        self._thread.join(timeout=10.0)
        super().destroy_node()


def main(args=None) -> int:
    rclpy.init(args=args)
    try:
        node = SimNode()
    except Exception as exc:  # noqa: BLE001 - a bad parameter ends in one line; a bug is re-raised
        from rclpy.exceptions import InvalidParameterException, ParameterException

        from mix3d_core.cli.main import EXIT_BAD_INPUT, bad_input_types, one_line

        rclpy.try_shutdown()
        if not isinstance(exc, (*bad_input_types(), ParameterException, InvalidParameterException)):
            raise
        print(f"[sim_node] error: {one_line(exc)}", file=sys.stderr, flush=True)
        return EXIT_BAD_INPUT
    executor = MultiThreadedExecutor(num_threads=2)
    executor.add_node(node)
    node.start()
    try:
        spin_until_shutdown(executor.spin)
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
