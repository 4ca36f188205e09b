"""The second hostile probe's cases for `bench_fault_injection.py`: safety that must not be
starved, links that must not be forged, floods, stamps from the past and the future, bad input
that must be counted once where it enters, and a stage that hangs instead of dying.

`HostileInjections` is mixed into the bench's `Bench` (it uses its probe, publishers and
`first_chunk_after`); `hostile_cases(b)` lists (name, injection, evidence) as `fault_cases.cases`
does, with one more evidence kind: ("value", node, key), a key of the node's /diagnostics status
(the adapter's safety counters). Injections that measure something (e-stop latency, chunk rates,
control-tick gaps, whether a bad joint state was counted again after camera_node) leave it in
`self.extra`, which the bench adds to the case's row; `expected_replacement` there names a node
the case replaces on purpose (not a death).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fault_cases import NAMES, Q
from mix3d_ros import transport
from mix3d_ros.graph.graph_tools import launcher_children, node_command

S = 1_000_000_000
STAGES = ("geometry_node", "encoder_node", "action_node")
JOINT_CAUSES = ("nonfinite_input", "joint_names", "out_of_limits")
ADAPTER = "fault_adapter"  # the ee_to_joint_node the adapter cases start (its controller topics are its own)
ADAPTER_STATUS = "ee_to_joint_node"  # the name its /diagnostics status carries (mix3d/<class NAME>)
ROBOT_XML = Path(__file__).resolve().parents[1] / "sim_bridge" / "sim_bridge" / "assets" / "wx250s_like.xml"


def stop_child(proc: subprocess.Popen) -> None:
    """Ctrl-C a node the bench started itself (not in a session of its own), SIGKILL after 10 s."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class HostileInjections:
    extra: dict

    # --- helpers ---------------------------------------------------------------------------
    def newest_frame_ns(self) -> int:
        frames = self.probe.get("/camera/primary/image_raw")
        return transport.stamp_ns(frames[-1].header.stamp) if frames else self.sim_ns()

    def _pair(self, img: np.ndarray, stamp: int) -> None:
        self.img_pub.publish(transport.image_msg(img, stamp))
        self.wrist_pub.publish(transport.image_msg(img, stamp))

    def _chunk(self, points: int, stamp: int):
        from mix3d_core.contract import action_chunk_msg

        msg = action_chunk_msg(np.zeros((points, 7)), stamp, dt=0.2, names=self.graph_names())
        msg.header.frame_id = "fault_injection"
        return msg

    def chunk_rate(self, t0: float, t1: float) -> float:
        n = sum(1 for ts, m in self.probe.timed("/mix3d/action_chunk")
                if t0 <= ts <= t1 and m.header.frame_id != "fault_injection")
        return round(n / max(t1 - t0, 1e-9), 2)

    def joint_gap(self, t0: float, t1: float) -> float | None:
        ts = [t for t, _ in self.probe.timed("/joint_states") if t0 <= t <= t1]
        return round(max(np.diff(ts)), 3) if len(ts) > 1 else None

    def stage_counts(self, causes) -> int:
        from mix3d_ros.nodes.diagnostics import status_values

        total = 0
        for node in STAGES:
            for msg in reversed(self.probe.get("/diagnostics")):
                got = status_values(msg, node)
                if got:
                    total += sum(int(got[2].get(f"drops_{c}", 0)) for c in causes)
                    break
        return total

    # --- injections (each returns the monotonic time the fault ended) -----------------------
    def image_flood(self, hz: float = 200.0):
        """Both views at `hz`, stamps ahead of the sim's newest frame and 1/hz apart: the flood the
        graph must thin where it enters instead of queueing; the chunk rate during it is kept."""
        def inject(seconds):
            img = np.zeros((224, 224, 3), np.uint8)
            base, t0, k = self.newest_frame_ns() + S // 10, time.monotonic(), 0
            before = self.chunk_rate(t0 - seconds, t0)
            while time.monotonic() - t0 < seconds:
                self._pair(img, base + int(k * S / hz))
                k += 1
                time.sleep(1.0 / hz)
            t1 = time.monotonic()
            self.extra = {"chunks_per_s_before": before, "chunks_per_s_during": self.chunk_rate(t0, t1),
                          "frames_sent": 2 * k}
            return t1
        return inject

    def lone_pair(self, behind_s: float, size: int = 224):
        """One synchronised pair stamped `behind_s` before the sim's newest frame: a stray, not a
        new clock; no chunk may carry its stamp."""
        def inject(seconds):
            # half a control period off the sim's own frame times, so no real frame has this stamp
            stamp = max(1, self.newest_frame_ns() - int(behind_s * S) + S // 10)
            t0 = time.monotonic()
            self._pair(np.zeros((size, size, 3), np.uint8), stamp)
            time.sleep(seconds)
            acted = any(ts > t0 and transport.stamp_ns(m.header.stamp) == stamp
                        for ts, m in self.probe.timed("/mix3d/action_chunk"))
            self.extra = {"chunk_on_the_stray_stamp": acted}
            return time.monotonic()
        return inject

    def small_frames(self, size: int = 8):
        def inject(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                self._pair(np.zeros((size, size, 3), np.uint8), self.newest_frame_ns() + S // 10)
                time.sleep(0.05)
            return time.monotonic()
        return inject

    def counted_once(self, make):
        """A bad joint state flood; `self.extra` gets how many drops of a joint cause the stages
        after camera_node added (goal 0: counted once, where it entered)."""
        flood = self.flood_joints(make)

        def inject(seconds):
            before = self.stage_counts(JOINT_CAUSES)
            t = flood(seconds)
            time.sleep(1.2)
            self.extra = {"counted_again_by_stages": self.stage_counts(JOINT_CAUSES) - before}
            return t
        return inject

    def forged_refs(self, fifo_dir: Path):
        """ShmRefs nobody published on the observation link: an offset past any mapping, a path
        out of /dev/shm to a FIFO (opening it used to block the stage forever)."""
        fifo = fifo_dir / "fifo"
        if not fifo.exists():
            os.mkfifo(fifo)
        ref_type = transport.msg_type("mix3d_msgs/msg/ShmRef")
        pub = self.probe.publisher("mix3d_msgs/msg/ShmRef", "/mix3d/observation/shm", transport.qos_reliable(10))

        def inject(seconds):
            # a real ring's name (if the graph made one: links under 1 MB per message go by DDS) with an
            # offset past any mapping; first, and between them, the path out of /dev/shm
            real = sorted(p.name for p in Path("/dev/shm").glob("mix3d_*_observation*"))
            forged = [(f"../../..{fifo}", 1, 0)] + [(n, int(n.split("_")[1]), 2 ** 62) for n in real[:1]]
            end, k = time.monotonic() + seconds, 0
            while time.monotonic() < end:
                name, pid, offset = forged[k % len(forged)]
                pub.publish(ref_type(header=transport.header(self.sim_ns()), message_type="mix3d_msgs/msg/Observation",
                                     host=Path("/proc/sys/kernel/random/boot_id").read_text().strip(), segment=name,
                                     publisher_pid=pid, slot=0, offset=offset, size=64, sequence=k, generation=1))
                k += 1
                time.sleep(0.05)
            self.extra = {"forged_kinds": ["path to a FIFO"] + (["offset 2^62 in a real ring"] if real else [])}
            return time.monotonic()
        return inject

    def chunk_flood_gaps(self, points: int, hz: float = 200.0, ahead_s: float = 0.0):
        """Valid chunks (or over-long / future ones) at `hz` into sim_node; the largest gap between
        two /joint_states during it is kept (the control tick's period is 0.2 s)."""
        def inject(seconds):
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                self.chunk_pub.publish(self._chunk(points, self.sim_ns(ahead_s)))
                time.sleep(1.0 / hz)
            t1 = time.monotonic()
            self.extra = {"joint_states_max_gap_s": self.joint_gap(t0, t1)}
            return t1
        return inject

    def estop_under_flood(self, node: str, points: int = 64):
        """`node`'s ~/estop called in the middle of a 200 Hz chunk flood: how long the service took
        (the safety callbacks must not queue behind the flood); then released."""
        def inject(seconds):
            t0, called = time.monotonic(), None
            while time.monotonic() - t0 < seconds:
                self.chunk_pub.publish(self._chunk(points, self.sim_ns()))
                if called is None and time.monotonic() - t0 > seconds / 2:
                    called = self.probe.trigger(f"/{node}/estop", timeout=60.0)[0]
                time.sleep(0.005)
            self.probe.trigger(f"/{node}/estop_release", timeout=60.0)
            self.extra = {"estop_service_latency_s": None if called is None else round(called, 3)}
            return time.monotonic()
        return inject

    def adapter(self):
        """An ee_to_joint_node on the sim's arm description, on a chunk topic and controller topics of
        its own (the sim runs its native chunk mode): a 10,000-point chunk (planning it froze the old
        adapter for ~47 s), then 64-point chunks at 20 Hz (the longest it plans) with its ~/estop
        called in the middle: the e-stop must not queue behind the planning."""
        def inject(seconds):
            topic, log_path = f"/{ADAPTER}/chunk", self.logs / f"{ADAPTER}.log"
            cmd = node_command("ee_to_joint_node", ADAPTER, {
                "robot_description_path": str(ROBOT_XML), "arm_controller_topic": f"/{ADAPTER}/arm",
                "gripper_controller_topic": f"/{ADAPTER}/gripper"}, str(self.logs))
            cmd += ["-r", f"/mix3d/action_chunk:={topic}"]
            proc = subprocess.Popen(cmd, stdout=open(log_path, "w"), stderr=subprocess.STDOUT,
                                    env={**os.environ, "OMP_NUM_THREADS": "1"})
            pub = self.probe.publisher(transport.TRAJECTORY, topic, transport.qos_reliable(10))
            try:
                self.probe.wait_for(lambda: "ee_to_joint_node started" in log_path.read_text(), 60.0)
                # a first call (a release, which changes nothing) matches the service's DDS endpoints,
                # so the e-stop's latency below is the node's, not discovery's
                self.probe.trigger(f"/{ADAPTER}/estop_release", timeout=60.0)
                pub.publish(self._chunk(10_000, time.time_ns()))  # the adapter runs on the wall clock
                time.sleep(1.0)
                t0, latency = time.monotonic(), None
                while time.monotonic() - t0 < seconds:
                    pub.publish(self._chunk(64, time.time_ns()))
                    if latency is None and time.monotonic() - t0 > seconds / 2:
                        latency, res = self.probe.trigger(f"/{ADAPTER}/estop", timeout=60.0)
                    time.sleep(0.05)
                self.probe.trigger(f"/{ADAPTER}/estop_release", timeout=60.0)
                time.sleep(1.2)  # one diagnostics period: the evidence is on /diagnostics
                self.extra = {"estop_service_latency_s": None if latency is None else round(latency, 3),
                              "estop_success": bool(latency is not None and res.success),
                              "adapter_alive": proc.poll() is None}
            finally:
                stop_child(proc)
            return time.monotonic()
        return inject

    def hang(self, node: str, seconds_stopped: float):
        """SIGSTOP `node` past the launcher's heartbeat timeout: alive, but stuck. The launcher must
        kill and respawn it (a dead process it respawned before; a hung one it could not see)."""
        def inject(seconds):
            pid = launcher_children(self.up.pid)[node]
            os.kill(pid, signal.SIGSTOP)
            time.sleep(seconds_stopped)
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
            self.extra = {"replaced": launcher_children(self.up.pid).get(node) not in (None, pid),
                          "expected_replacement": [node]}
            return time.monotonic()
        return inject


def hostile_cases(b, work: Path) -> list[tuple[str, object, tuple | None]]:
    js = b.flood_joints
    return [
        # safety that cannot be starved
        ("adapter: 10,000-point chunk, then e-stop while planning 64-point chunks at 20 Hz", b.adapter(), ("value", ADAPTER_STATUS, "safety_too_long")),
        ("sim_node: e-stop during a 200 Hz chunk flood", b.estop_under_flood("sim_node"), None),
        ("chunk of 10,000 points into sim_node", b.chunk_flood_gaps(10_000, hz=20.0), ("stats", "safety_too_long")),
        ("chunk stamped 60 s ahead into sim_node", b.chunk_flood_gaps(8, hz=10.0, ahead_s=60.0), ("stats", "safety_too_new")),
        ("chunk flood 200 Hz: control-tick gaps", b.chunk_flood_gaps(16), None),
        # links that cannot be forged
        ("forged ShmRef (path to a FIFO; offset 2^62)", b.forged_refs(work), ("diag", "geometry_node", "bad_message")),
        # floods, stamps, sizes, characters
        ("camera flood 200 Hz, both views", b.image_flood(), ("diag", "camera_node", "decimated")),
        ("camera lone pair 30 s in the past", b.lone_pair(30.0), ("diag", "camera_node", "far_past")),
        ("camera 8x8 frames", b.small_frames(8), ("diag", "camera_node", "undersize")),
        ("instruction with U+202E and control characters", b.instruction("put the\u202e carrot\x07 on the plate"),
         ("diag", "encoder_node", "instruction_control_chars")),
        ("joint_states NaN counted once in the graph", b.counted_once(lambda k: (NAMES, np.r_[np.nan, Q[1:]])),
         ("diag", "camera_node", "nonfinite_input")),
        ("joint_states missing joint counted once in the graph", b.counted_once(lambda k: (NAMES[:7], Q[:7])),
         ("diag", "camera_node", "joint_names")),
        # a stage that hangs: the launcher's heartbeat watch
        ("encoder_node hung 14 s (SIGSTOP past the heartbeat timeout)", b.hang("encoder_node", 14.0),
         ("uplog", r"encoder_node \(pid \d+\) is alive but sent no heartbeat")),
    ]
