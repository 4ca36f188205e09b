"""`mix3d collect --live`: expert demonstrations recorded from a real ROS graph.

Three nodes on loopback DDS: `sim_node` (the robot), an expert node that answers every new
observation with a one-step action chunk on /mix3d/action_chunk, and the `recorder_node`
writing one bag per episode. The expert is an oracle: it reads the sim's privileged state (object
poses) in-process, as `mix3d_core.train.collect` does, so both modes record the same
demonstrations; only the transport differs.

The sim runs in `lockstep`: it executes each one-step chunk and then waits, clock stopped, for
the chunk planned on its newest observation. A real-time sim would hold the arm whenever the
expert's answer was late (a loaded machine) and end an episode before the last chunk reached the
recorder, so the live bags would differ from the in-process ones by timing alone.
Run as ``python -m mix3d_ros.graph.collect_live`` (the `mix3d collect --live` verb starts it in a
child process so the `mix3d` process itself never imports rclpy).
"""
from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from mix3d_core import contract
from mix3d_core.train.collect import EpisodeRecord, parse_tasks, prepare_output, write_summary
from mix3d_ros.qos_bridge import topic_qos
from mix3d_ros.nodes.recorder_node import RecorderNode
from mix3d_ros.transport import RawPublisher

logger = logging.getLogger(__name__)


class ExpertNode(Node):
    """Scripted expert behind the action-chunk topic: one chunk per new observation stamp."""

    def __init__(self, sim, **kwargs) -> None:
        super().__init__("expert_node", **kwargs)
        from sim_bridge.expert import ScriptedExpert

        self.sim = sim
        self.expert = ScriptedExpert(sim.env)
        self.names = tuple(contract.EE_ACTION_NAMES)
        self.pub = RawPublisher(self, contract.TRAJECTORY, contract.ACTION_TOPIC, topic_qos(contract.ACTION_TOPIC))
        self.create_subscription(JointState, contract.JOINT_STATES_TOPIC, self._on_state,
                                 topic_qos(contract.JOINT_STATES_TOPIC))
        self._armed = False
        self._last_stamp = -1
        self.sent = 0
        self._lock = threading.Lock()

    def arm(self) -> None:
        """Plan for the episode the sim was just reset to (call while the sim is not ticking)."""
        with self._lock:
            self.expert.reset()
            self._armed, self._last_stamp = True, -1

    def disarm(self) -> None:
        with self._lock:
            self._armed = False

    def _on_state(self, msg: JointState) -> None:
        self.answer(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def answer(self, stamp_ns: int) -> None:
        """One chunk for the observation stamped `stamp_ns` (at most one per stamp)."""
        from sim_bridge.rotations import mat_to_quat

        with self._lock, self.sim._lock:
            # re-delivered or already-answered observations get no second chunk
            if not self._armed or self.sim.episode_done or stamp_ns <= self._last_stamp:
                return
            env = self.sim.env
            site = env.index.site
            ee = np.concatenate([env.data.site_xpos[site], mat_to_quat(env.data.site_xmat[site].reshape(3, 3))])

            class _Obs:  # the expert reads only the gripper pose of the observation
                ee_pose = ee

            action = self.expert.act(_Obs)  # [7]
            self._last_stamp = stamp_ns
        self.pub.publish(contract.action_chunk_msg(action[None], stamp_ns, self.sim.cfg.control_dt, self.names))
        self.sent += 1


def _wait(pred, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise TimeoutError(f"live collect: timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.01)


def collect_live(tasks: list[str], episodes: int, out_dir: str | Path, *, seed: int = 0,
                 image_size: int = 224, max_steps: int | None = None, real_time_factor: float = 1.0,
                 episode_timeout: float = 120.0) -> list[EpisodeRecord]:
    from sim_bridge.ros.sim_node import SimNode
    from tqdm import tqdm

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out, plans = prepare_output(tasks, episodes, out_dir, seed)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    # resend_period: a re-published waiting observation would be recorded twice; the expert answers
    # in milliseconds, so the resend is only a guard against a lost message
    sim_kw = {"image_size": image_size, "real_time_factor": real_time_factor, "task": plans[0].task,
              "seed": plans[0].seed, "lockstep": True, "resend_period": 30.0}
    if max_steps:
        sim_kw["max_steps"] = max_steps
    sim = SimNode(context=ctx, **sim_kw)
    # sim_node publishes an episode's reset observation just before its START event, and the
    # recorder opens the bag on START, so that observation would be lost (or, as DDS does not
    # order across topics, sometimes kept, and then twice). While resetting, the observation is
    # held back here and published once START is out. Publishing the rendered arrays from this
    # thread is fine; rendering is not (the GL context belongs to the sim thread).
    publish_obs, held = sim._publish_obs, {}

    def _publish_or_hold(obs) -> None:
        if held.get("resetting"):
            held["obs"] = obs
            sim.newest_obs_stamp = sim.sim_time  # what publishing would have set (START's stamp)
        else:
            publish_obs(obs)

    sim._publish_obs = _publish_or_hold
    expert = ExpertNode(sim, context=ctx)
    recorder = RecorderNode(context=ctx, parameter_overrides=[
        Parameter("out_dir", value=str(out)), Parameter("flush_interval", value=0.2)])
    executor = MultiThreadedExecutor(num_threads=4, context=ctx)
    for node in (sim, expert, recorder):
        executor.add_node(node)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    records: list[EpisodeRecord] = []
    ours: dict[str, Path] = {}
    try:
        needed = set(contract.boundary_topics(list(sim.cfg.cameras)))
        _wait(lambda: needed <= set(recorder.subs), 30.0, f"the recorder to subscribe {sorted(needed)}")
        for plan in tqdm(plans, desc="collect (live)", unit="episode"):
            sim.stop()
            expert.disarm()
            time.sleep(0.3)  # let the previous episode's tail pass the recorder's reorder window
            held["resetting"] = True
            try:
                episode_id = sim.reset_episode(plan.task, plan.seed)
            finally:
                held["resetting"] = False
            expert.arm()
            time.sleep(0.05)  # START ahead of the reset observation at the recorder
            with sim._lock:
                publish_obs(held.pop("obs"))
            accepted = sim.chunk_executor.stats.accepted
            # lockstep: the running sim waits, clock stopped, for the chunk of this observation; it
            # takes chunks in from its mailbox only while it runs, so it must run before one arrives
            sim.start()
            try:
                _wait(lambda: sim.chunk_executor.stats.accepted > accepted, 2.0, "the first action chunk")
            except TimeoutError:
                # joint states are best effort: on a loaded machine the one reset observation can be
                # lost, and re-publishing it would record it twice; answer its stamp directly instead
                logger.warning("no chunk 2 s after the reset observation of %s: answering it directly",
                               plan.episode_id)
                expert.answer(int(round(sim.newest_obs_stamp * 1e9)))  # the stamp as the sim wrote it
                _wait(lambda: sim.chunk_executor.stats.accepted > accepted, 10.0, "the first action chunk")
            _wait(lambda: sim.episode_done, episode_timeout, f"episode {plan.episode_id} to end")
            sim.stop()
            bag = out / episode_id  # the recorder names a bag after the sim's episode id
            # metadata.yaml is the last file the writer makes when it closes the bag
            _wait(lambda: (bag / "metadata.yaml").is_file(), 10.0, f"the recorder to close {bag}")
            target = out / plan.episode_id
            shutil.move(str(bag), str(target))
            ours[episode_id] = target
            records.append(EpisodeRecord(plan.episode_id, plan.task, plan.seed, bool(sim.episode_success),
                                         int(sim.env.step_count), str(target)))
    finally:
        sim.stop()
        executor.shutdown()
        recorder.close()
        for node in (sim, expert, recorder):
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        spin.join(timeout=5.0)
        # a start-up episode (before the first reset) is not one of ours (lockstep makes none; a guard)
        for bag in recorder.recorder.bags:
            if bag.exists() and bag not in ours.values() and bag.parent == out:
                shutil.rmtree(bag)
        write_summary(out, records, "live")
    return records


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mix3d collect --live")
    ap.add_argument("--tasks", default="all")
    ap.add_argument("--episodes", type=int, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--image-size", type=int, default=224)
    ap.add_argument("--max-steps", type=int, default=None)
    ap.add_argument("--real-time-factor", type=float, default=1.0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        tasks = parse_tasks(args.tasks)
        records = collect_live(tasks, args.episodes, args.out, seed=args.seed, image_size=args.image_size,
                               max_steps=args.max_steps, real_time_factor=args.real_time_factor)
    except (ValueError, TimeoutError, FileExistsError) as exc:
        print(f"mix3d collect --live: {exc}", file=sys.stderr)
        return 2
    print(f"collected {len(records)} episodes ({sum(r.success for r in records)} successful) into {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
