"""The case table of `bench_fault_injection.py`: every fault the first hostile probe found, then
faults judged likely on a real robot (the second probe's cases are in `fault_hostile.py`).

Each case is (name, injection, evidence). The injection is built from a `Bench` (the harness);
the evidence says where the stack records the case:
- ("diag", node, cause): the node's `drops_<cause>` counter on /diagnostics (a counted drop, and
  the node logs it, throttled per cause),
- ("stats", key): sim_node's ChunkExecutor counter on /sim_node/stats (it also logs rejections),
- ("uplog", regex): a line of the launcher's log (respawn of a dead node),
- ("none",): a fault nothing in the stack detects yet (reported as not counted),
- None: a valid or benign input that nothing needs to count (the row still reports deaths,
  non-finite chunks and recovery); rows say "not applicable" rather than claim a count.
"""
from __future__ import annotations

import re
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from mix3d_ros import transport

S = 1_000_000_000
NAMES = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate",
         "left_finger", "right_finger")
Q = np.array([0.0, -0.2, 0.3, 0.0, 0.5, 0.0, 0.02, -0.02])
PERM = [7, 6, 5, 4, 3, 2, 1, 0]
INSTRUCTION = "put carrot on plate"


def _img(h: int = 224, w: int = 224, value: int = 0) -> np.ndarray:
    return np.full((h, w, 3), value, np.uint8)


def _wall(offset_s: float = 0.0) -> int:
    return time.time_ns() + int(offset_s * S)


def _edit(msg, **fields):
    for k, v in fields.items():
        setattr(msg, k, v)
    return msg


def _raw_image(encoding: str, channels: int, stamp_ns: int):
    h = w = 224
    return transport.msg_type(transport.IMAGE)(header=transport.header(stamp_ns), height=h, width=w, encoding=encoding, is_bigendian=0,
                          step=w * channels, data=np.zeros(h * w * channels, np.uint8))


def _empty_image():
    return transport.msg_type(transport.IMAGE)(header=transport.header(0), height=0, width=0, encoding="rgb8", is_bigendian=0,
                          step=0, data=np.zeros(0, np.uint8))


def cases(b) -> list[tuple[str, object, tuple | None]]:
    """Stamps: the sim stamps with sim time, so stamps meant as "now" for the graph come from
    the sim's /clock (`b.sim_ns`); "ahead of this node's clock" cases use the wall clock, which
    is ahead of sim time."""
    # joint-state faults are counted by camera_node, where /joint_states enters the split graph
    js, img, chunk, now = b.flood_joints, b.images, b.chunks, b.sim_ns
    probe = [
        # NaN, inf or huge joint states (the policy used to turn them into NaN chunks)
        ("joint_states NaN", js(lambda k: (NAMES, np.r_[np.nan, Q[1:]])), ("diag", "camera_node", "nonfinite_input")),
        ("joint_states inf", js(lambda k: (NAMES, np.r_[Q[:3], np.inf, Q[4:]])), ("diag", "camera_node", "nonfinite_input")),
        ("joint_states 1e6", js(lambda k: (NAMES, np.r_[1e6, Q[1:]])), ("diag", "camera_node", "out_of_limits")),
        # joint names and order
        ("joint_states missing joint", js(lambda k: (NAMES[:7], Q[:7])), ("diag", "camera_node", "joint_names")),
        ("joint_states renamed joint", js(lambda k: (("base",) + NAMES[1:], Q)), ("diag", "camera_node", "joint_names")),
        ("joint_states reordered (mapped by name)", js(lambda k: ([NAMES[i] for i in PERM], Q[PERM])), None),
        ("joint_states 7 names for 8 positions", js(lambda k: (NAMES[:7], Q)), ("diag", "camera_node", "joint_names")),
        # stamps
        ("camera future stamp (+1 h)", img(lambda: transport.image_msg(_img(), _wall(3600))), ("diag", "camera_node", "future")),
        ("camera past stamp (0.5 s old)", img(lambda: transport.image_msg(_img(), now(-0.5))), ("diag", "camera_node", "stale")),
        ("camera pair skew 50 ms", b.image_pairs(0.05), ("diag", "camera_node", "skew")),
        # silent acceptance or loss
        ("camera size mismatch (crop)", img(lambda: _edit(transport.image_msg(_img(), 0), height=112)), ("diag", "camera_node", "bad_image")),
        ("camera zero size", img(_empty_image), ("diag", "camera_node", "bad_image")),
        ("camera 4000x4000", img(lambda: transport.image_msg(_img(4000, 4000), 0), 1.0), ("diag", "camera_node", "oversize|lost_in_transport")),
        ("camera unsupported encoding 16UC1", img(lambda: _raw_image("16UC1", 2, 0)), ("diag", "camera_node", "bad_image")),
        ("camera row step too small", img(lambda: _edit(transport.image_msg(_img(), 0), step=224)), ("diag", "camera_node", "bad_image")),
        # instruction length
        ("instruction 100 kB", b.instruction("put the carrot on the plate " * 3600), ("diag", "encoder_node", "instruction_capped")),
        # the probe's sim_node cases: malformed chunks into the robot side
        ("chunk NaN into sim_node", chunk(lambda t: np.full((8, 7), np.nan)), ("stats", "rejected")),
        ("chunk inf into sim_node", chunk(lambda t: np.r_[np.zeros((7, 7)), np.full((1, 7), np.inf)]), ("stats", "rejected")),
        ("chunk wrong joint names", chunk(lambda t: np.zeros((8, 7)), names=[f"j{i}" for i in range(7)]), ("stats", "rejected")),
        ("chunk with no points", chunk(lambda t: np.zeros((0, 7))), ("stats", "rejected")),
    ]
    robot = [
        # stamps and clocks of a real robot: NTP steps, a camera restarted with a new clock
        ("camera clock jump back 30 s", img(lambda: transport.image_msg(_img(), now(-30))), ("diag", "camera_node", "clock_jump")),
        # ahead by more than future_tolerance if the node clock is sim time; else the sim's frames
        # that follow are 2 s behind it: a clock jump; and a primary view 2 s ahead of the wrist
        # view cannot be paired with it: skew
        ("camera clock jump forward 2 s", img(lambda: transport.image_msg(_img(), now(2))), ("diag", "camera_node", "future|clock_jump|skew")),
        ("camera stamp zero (driver without a clock)", img(lambda: transport.image_msg(_img(), 0)), ("diag", "camera_node", "clock_jump")),
        ("joint_states stamped 1 h ahead", js(lambda k: (NAMES, Q), stamp=lambda: _wall(3600)), None),
        ("joint_states stamp zero", js(lambda k: (NAMES, Q), stamp=lambda: 0), None),
        # joint-state faults of real drivers
        ("joint_states -inf", js(lambda k: (NAMES, np.r_[Q[:5], -np.inf, Q[6:]])), ("diag", "camera_node", "nonfinite_input")),
        ("joint_states waist 10 rad (encoder wrap)", js(lambda k: (NAMES, np.r_[10.0, Q[1:]])), ("diag", "camera_node", "out_of_limits")),
        ("joint_states duplicate names", js(lambda k: (NAMES[:7] + ("waist",), Q)), ("diag", "camera_node", "joint_names")),
        ("joint_states empty message", js(lambda k: ((), np.zeros(0))), ("diag", "camera_node", "joint_names")),
        ("joint_states NaN velocity only", js(lambda k: (NAMES, Q), velocity=np.full(8, np.nan)), None),
        ("joint_states 1 kHz flood", js(lambda k: (NAMES, Q), period=0.001), None),
        ("joint_states alternating NaN / good", js(lambda k: (NAMES, Q if k % 2 else np.r_[np.nan, Q[1:]])),
         ("diag", "camera_node", "nonfinite_input")),
        # camera faults: formats, content, rates
        ("camera bgr8 frames", img(lambda: _raw_image("bgr8", 3, now())), None),
        ("camera mono8 frames", img(lambda: _raw_image("mono8", 1, now())), None),
        ("camera all-white frames", img(lambda: transport.image_msg(_img(value=255), now())), None),
        ("camera 200 Hz burst", img(lambda: transport.image_msg(_img(), now()), 0.005), None),
        ("camera truncated data", img(lambda: _edit(transport.image_msg(_img(), 0), data=np.zeros(1000, np.uint8))),
         ("diag", "camera_node", "bad_image")),
        ("camera odd size 225x223", img(lambda: transport.image_msg(_img(223, 225), now())), None),
        # instructions from an operator / an LLM planner
        ("instruction changes mid-chunk (every 0.1 s)", b.instruction_changes(0.1), None),
        ("instruction empty", b.instruction(""), None),
        ("instruction unicode + control chars", b.instruction("mets la carotte 🥕 sur l'assiette\n\t\x07"), None),
        ("instruction 10 kB", b.instruction("put the carrot on the plate " * 360), ("diag", "encoder_node", "instruction_capped")),
        # the robot side: a second publisher or a bad driver-side chunk
        ("chunk huge delta (1e3 rad)", chunk(lambda t: np.full((8, 7), 1e3)), None),
        ("chunk flood 200 Hz (valid)", chunk(lambda t: np.zeros((8, 7)), period=0.005), None),
        ("chunk stamped 10 s old", chunk(lambda t: np.zeros((8, 7)), age_s=10.0), ("stats", "dropped_stale")),
        # processes that stall (a hung driver, swap, a debugger) rather than die
        ("camera_node frozen 2 s (SIGSTOP)", b.freeze("camera_node"), None),
        ("geometry_node frozen 2 s", b.freeze("geometry_node"), None),
        ("encoder_node frozen 2 s", b.freeze("encoder_node"), None),
        ("action_node frozen 2 s", b.freeze("action_node"), None),
        ("sim_node frozen 2 s (robot driver stall)", b.freeze("sim_node"), None),
        ("CPU hog on one core", b.cpu_hog(), None),
        # graph mistakes: a second launch of the same node / two policies at once
        ("duplicate node name (second action_node)", b.extra_node("action_node"), ("diag", "action_node", "duplicate_node")),
        ("two policy nodes publishing at once", b.extra_node("action_node_b"), ("diag", "action_node", "competing_publishers")),
    ]
    return probe + robot


def kill_evidence(node: str) -> tuple:
    return ("uplog", rf"{node} exited with code -9 after [\d.]+ s; respawning")


def _after(stamps: list[float], t0: float) -> float | None:
    return next((round(x - t0, 2) for x in stamps if x > t0), None)


def respawn_timeline(work: Path, node: str, kill_wall: float, recovery_s: float | None) -> dict:
    """When the respawned ``node`` reached each step (seconds after the kill) and what each step
    took. The steps are timestamped lines: the launcher's "started <node>" (up.log), then the
    node's own log: "loading the <stage> stage" (interpreter, node imports and rclpy are up),
    "loaded ... in T s (import torch a s, ...)" (with the loader's own split of T), "<node>
    started" (its topics exist); `recovery_s` is the first chunk after the kill."""
    up = (work / "up.log").read_text()
    text = (work / "logs" / f"{node}.log").read_text()
    launched = [datetime.strptime(m, "%Y-%m-%d %H:%M:%S,%f").timestamp()
                for m in re.findall(rf"^(\S+ \S+) INFO \S+: started {node} \(pid", up, re.M)]
    ros = lambda what: [float(m) for m in re.findall(rf"\[(\d+\.\d+)\] \[[^\]]+\]: {what}", text)]  # noqa: E731
    at = {"process_started_s": _after(launched, kill_wall), "loading_s": _after(ros("loading the "), kill_wall),
          "model_loaded_s": _after(ros("loaded "), kill_wall), "node_started_s": _after(ros(r"\w+ started"), kill_wall)}
    loads = [(float(t), part) for t, part in re.findall(r"\[(\d+\.\d+)\] \[[^\]]+\]: loaded .*? in [\d.]+ s \(([^;)]*)", text)]
    split = next((part for t, part in loads if t > kill_wall), "")
    steps = {k: float(v) for k, v in re.findall(r"([a-z +]+?) ([\d.]+) s(?:, |$)", split)}
    span = lambda a, b: None if at[a] is None or at[b] is None else round(at[b] - at[a], 2)  # noqa: E731
    phases = {"kill -> process start (launcher: notice + respawn delay)": at["process_started_s"],
              "process start -> loading (interpreter, node imports, rclpy init)": span("process_started_s", "loading_s"),
              **{f"loading: {k}": v for k, v in steps.items()},
              "loaded -> started (publishers, subscriptions)": span("model_loaded_s", "node_started_s"),
              "started -> first chunk (next input, first inference, downstream stages)":
                  None if recovery_s is None or at["node_started_s"] is None else round(recovery_s - at["node_started_s"], 2)}
    return at | {"respawn_phases_s": phases}


def summarize(rows: list[dict]) -> dict:
    """The goals over all cases: deaths 0, non-finite 0, recovery <= 2 s (10 s for a kill), all counted."""
    kills = [r for r in rows if r["case"].startswith("SIGKILL")]
    faults = [r for r in rows if r not in kills]
    rec = [r["recovery_s"] for r in faults if r["recovery_s"] is not None]
    countable = [r for r in rows if isinstance(r["logged_and_counted"], bool)]
    estops = [r["estop_service_latency_s"] for r in rows if r.get("estop_service_latency_s") is not None]
    gaps = [r["joint_states_max_gap_s"] for r in rows if r.get("joint_states_max_gap_s") is not None]
    return {
        "estop_service_latency_max_s": max(estops, default=None),
        "joint_states_max_gap_s": max(gaps, default=None),
        "counted_again_by_stages": sum(r.get("counted_again_by_stages", 0) for r in rows),
        "cases": len(rows), "node_deaths": sum(r["node_deaths"] for r in rows),
        "nonfinite_on_boundary": sum(r["nonfinite_on_boundary"] for r in rows),
        "recovery_max_s": max(rec, default=None),
        "recovered_within_2_s": sum(x <= 2.0 for x in rec), "input_cases": len(faults),
        "not_recovered": [r["case"] for r in faults if r["recovery_s"] is None],
        "kill_recovery_s": {r["case"]: r["recovery_s"] for r in kills},
        "countable_cases": len(countable), "logged_and_counted": sum(r["logged_and_counted"] for r in countable),
        "not_counted": [r["case"] for r in countable if not r["logged_and_counted"]],
    }
