"""The task runner of a ROS-graph evaluation: one rclpy node that resets the sim and watches.

It calls `/sim_node/reset`, follows `/mix3d/episode` (START/END), and times the policy graph
from the outside: the wall time between receiving an observation (`/joint_states`, published
with the camera images) and receiving the action chunk stamped with it. It never publishes, so
the graph under test is exactly what a robot would run.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from mix3d_core import contract
from mix3d_core.contract import DIAGNOSTICS_TOPIC, EPISODE_EVENT, EVENT_END, EVENT_START
from mix3d_ros import transport as tr
from mix3d_ros.qos_bridge import topic_qos

RESET_SERVICE = contract.SIM_RESET_SERVICE


@dataclass
class EpisodeEnd:
    episode_id: str
    task: str
    seed: int
    success: bool
    steps: int
    start_stamp_ns: int
    end_stamp_ns: int


class EvalDriver:
    """Background-spun node; every method is safe to call from the main thread."""

    def __init__(self, context, name: str = "mix3d_eval_driver") -> None:
        import rclpy
        from mix3d_msgs.srv import ResetEpisode
        from rclpy.executors import SingleThreadedExecutor

        self._srv = ResetEpisode
        self.node = rclpy.create_node(name, context=context)
        self.lock = threading.Lock()
        self.starts: dict[str, int] = {}          # episode id -> START stamp (ns)
        self.ends: dict[str, object] = {}         # episode id -> END event
        self.obs_t: dict[int, float] = {}         # observation stamp -> first receipt (monotonic)
        self.chunk_t: dict[int, float] = {}       # chunk stamp -> first receipt (monotonic)
        self.last_activity = time.monotonic()    # last new observation or chunk stamp
        self.diagnostics: set[str] = set()        # "mix3d/<stage>" names that reported
        tr.raw_subscription(self.node, EPISODE_EVENT, contract.EPISODE_TOPIC, self._on_event,
                            topic_qos(contract.EPISODE_TOPIC))
        tr.raw_subscription(self.node, tr.JOINT_STATE, contract.JOINT_STATES_TOPIC, self._on_obs,
                            topic_qos(contract.JOINT_STATES_TOPIC))
        tr.raw_subscription(self.node, tr.TRAJECTORY, contract.ACTION_TOPIC, self._on_chunk,
                            tr.qos_reliable(depth=10))  # a deeper queue: the driver times every chunk
        tr.raw_subscription(self.node, tr.DIAGNOSTIC_ARRAY, DIAGNOSTICS_TOPIC, self._on_diag,
                            tr.qos_reliable(depth=50))
        self.reset_client = self.node.create_client(ResetEpisode, RESET_SERVICE)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, name="eval_driver", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - the context was shut down under us
                if self._stop:
                    return
                raise

    # --- callbacks (executor thread) -----------------------------------------------------------
    def _on_event(self, msg) -> None:
        with self.lock:
            if msg.event == EVENT_START:
                self.starts[msg.episode_id] = tr.stamp_ns(msg.header.stamp)
            elif msg.event == EVENT_END:
                self.ends[msg.episode_id] = msg

    def _on_obs(self, msg) -> None:
        now = time.monotonic()
        stamp = tr.stamp_ns(msg.header.stamp)
        with self.lock:
            if stamp not in self.obs_t:  # a lockstep sim re-publishes a waiting observation: no progress
                self.obs_t[stamp] = self.last_activity = now

    def _on_chunk(self, msg) -> None:
        now = time.monotonic()
        stamp = tr.stamp_ns(msg.header.stamp)
        with self.lock:
            if stamp not in self.chunk_t:
                self.chunk_t[stamp] = self.last_activity = now

    def _on_diag(self, msg) -> None:
        with self.lock:
            self.diagnostics.update(st.name for st in msg.status)

    # --- queries (main thread) ----------------------------------------------------------------
    def reported(self, stages: list[str]) -> list[str]:
        """The stages among `stages` that have not published diagnostics yet."""
        with self.lock:
            return [s for s in stages if f"mix3d/{s}" not in self.diagnostics]

    def subscribers(self, topic: str) -> set[str]:
        return {i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)}

    def reset(self, task: str, seed: int, timeout: float) -> str:
        """Reset the sim to (task, seed); returns the new episode id."""
        if not self.reset_client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f"service {RESET_SERVICE} not available after {timeout:.0f} s")
        req = self._srv.Request(task=task, seed=int(seed))
        fut = self.reset_client.call_async(req)
        end = time.monotonic() + timeout
        while not fut.done():
            if time.monotonic() > end:
                raise TimeoutError(f"{RESET_SERVICE} ({task}, seed {seed}) gave no answer in {timeout:.0f} s")
            time.sleep(0.005)
        res = fut.result()
        if not res.success:
            raise RuntimeError(f"{RESET_SERVICE} refused ({task}, seed {seed}): {res.message}")
        with self.lock:
            self.last_activity = time.monotonic()
        return res.episode_id

    def end_of(self, episode_id: str) -> EpisodeEnd | None:
        with self.lock:
            ev, start = self.ends.get(episode_id), self.starts.get(episode_id)
        if ev is None:
            return None
        end_ns = tr.stamp_ns(ev.header.stamp)
        return EpisodeEnd(episode_id, ev.task, int(ev.seed), bool(ev.success), int(ev.steps),
                          start if start is not None else end_ns, end_ns)

    def idle_s(self) -> float:
        with self.lock:
            return time.monotonic() - self.last_activity

    def plan_latencies(self, end: EpisodeEnd, every: int, dt_s: float) -> list[float]:
        """Observation -> chunk wall latency at the steps the robot waited for a plan (0, k, 2k...)."""
        dt_ns = dt_s * 1e9
        out = []
        with self.lock:
            for stamp, t_chunk in sorted(self.chunk_t.items()):
                if not end.start_stamp_ns <= stamp <= end.end_stamp_ns or stamp not in self.obs_t:
                    continue
                step = round((stamp - end.start_stamp_ns) / dt_ns)
                if step % every == 0 and step < end.steps:
                    out.append(max(0.0, t_chunk - self.obs_t[stamp]))
            # this episode's stamps are never looked at again
            for table in (self.obs_t, self.chunk_t):
                for stamp in [s for s in table if s <= end.end_stamp_ns]:
                    del table[stamp]
        return out

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=5.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
