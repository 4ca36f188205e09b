"""Fault injection against the live `mix3d up sim_split` graph (issue 22), first version.

Starts the default sim_split profile (CPU budget and respawn as shipped) with a checkpoint, waits
until sim_node accepts chunks, then runs each case in turn: inject the fault for a few seconds,
stop, and measure. Per case (JSON):
- node_deaths: children that exited other than the one a case kills on purpose (goal 0),
- nonfinite_on_boundary: action chunks on /mix3d/action_chunk with a NaN/inf value (goal 0),
- recovery_s: end of the fault (or the kill) -> first chunk computed after it (goal <= 2 s for
  bad input, <= 10 s for a killed stage),
- counted: the diagnostics counter / launcher log line that records the case; logged+counted.
Kill cases also report the respawn timeline (process start, model loaded, first chunk) and the
joint motion after the kill (blind motion, goal <= 2 control periods).

    OMP_NUM_THREADS=1 python benchmarks/bench_fault_injection.py --ckpt checkpoints/mix3d_tiny_gated \
        --out benchmarks/results_fault_injection.json
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mix3d_ros import transport as tr
from mix3d_ros.diagnostics import status_values
from mix3d_ros.graph_tools import Probe, save_tiny_checkpoint

CHUNKS, JOINTS, DIAG = "/mix3d/action_chunk", "/joint_states", "/diagnostics"
S = 1_000_000_000
DT = 0.2


def children(pid: int) -> dict[str, int]:
    out = {}
    for task in Path(f"/proc/{pid}/task").glob("*"):
        for c in (task / "children").read_text().split():
            try:
                cmd = Path(f"/proc/{c}/cmdline").read_bytes().decode().split("\0")
            except FileNotFoundError:
                continue
            name = next((a.split(":=")[1] for a in cmd if a.startswith("__node:=")), None)
            if name:
                out[name] = int(c)
    return out


class Bench:
    def __init__(self, probe: Probe, up: subprocess.Popen, logs: Path):
        self.probe, self.up, self.logs = probe, up, logs
        self.nonfinite = 0
        probe.listen(tr.TRAJECTORY, CHUNKS, tr.qos_reliable(10), on_msg=self._check_chunk)
        probe.listen(tr.JOINT_STATE, JOINTS, tr.qos_sensor())
        probe.listen(tr.DIAGNOSTIC_ARRAY, DIAG, tr.qos_reliable(50))
        self.js_pub = probe.publisher(tr.JOINT_STATE, JOINTS, tr.qos_sensor())
        self.img_pub = probe.publisher(tr.IMAGE, "/camera/primary/image_raw", tr.qos_sensor())
        self.instr_pub = probe.publisher(tr.STRING, "/mix3d/instruction", tr.qos_reliable(10, latched=True))

    def _check_chunk(self, msg) -> None:
        if not all(np.all(np.isfinite(p.positions)) for p in msg.points):
            self.nonfinite += 1

    def drops(self, node: str, cause: str) -> int:
        for msg in reversed(self.probe.get(DIAG)):
            got = status_values(msg, node)
            if got:
                return int(got[2].get(f"drops_{cause}", 0))
        return 0

    def first_chunk_after(self, t: float, timeout: float, min_stamp_ns: int = -1) -> float | None:
        """Seconds from ``t`` to the first chunk received after it, planned on an observation
        stamped after ``min_stamp_ns`` (so chunks still in flight at a kill do not count)."""
        def first():
            return next((ts for ts, m in self.probe.timed(CHUNKS)
                         if ts > t and tr.stamp_ns(m.header.stamp) > min_stamp_ns), None)
        ok = self.probe.wait_for(lambda: first() is not None, timeout)
        return first() - t if ok else None

    def run_case(self, name: str, inject, seconds: float, counted: tuple[str, str] | None,
                 kill: str | None = None) -> dict:
        kids0, nf0 = children(self.up.pid), self.nonfinite
        before = self.drops(*counted) if counted else 0
        t_end = inject(seconds)
        recovery = self.first_chunk_after(t_end, 60.0 if kill else 20.0,
                                          self.kill_stamp_ns + int(2 * DT * S) if kill else -1)
        time.sleep(1.5)  # diagnostics are published every second
        kids1 = children(self.up.pid)
        deaths = [n for n in kids0 if n != kill and kids1.get(n) != kids0[n]]
        row = {"case": name, "node_deaths": len(deaths), "died": deaths,
               "nonfinite_on_boundary": self.nonfinite - nf0,
               "recovery_s": None if recovery is None else round(recovery, 2)}
        if counted:
            row["counted"] = f"{counted[0]} drops_{counted[1]} +{self.drops(*counted) - before}"
            row["logged_and_counted"] = self.drops(*counted) > before
        print(json.dumps(row), flush=True)
        return row

    # --- injections: each returns the wall (monotonic) time the fault ended ---------------
    def flood_joints(self, make):
        def inject(seconds):
            end = time.monotonic() + seconds
            k = 0
            while time.monotonic() < end:
                names, pos = make(k)
                # stamped like the sim's newest state, so camera_node attaches it to observations
                self.js_pub.publish(tr.T(tr.JOINT_STATE)(header=tr.header_msg(0), name=list(names),
                                                         position=np.asarray(pos, float), velocity=np.zeros(0),
                                                         effort=np.zeros(0)))
                k += 1
                time.sleep(0.01)
            return time.monotonic()
        return inject

    def images(self, make, period: float = 0.05):
        def inject(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                self.img_pub.publish(make())
                time.sleep(period)
            return time.monotonic()
        return inject

    def instruction(self, text):
        def inject(seconds):
            self.instr_pub.publish(tr.T(tr.STRING)(data=text))
            time.sleep(seconds)
            self.instr_pub.publish(tr.T(tr.STRING)(data="put carrot on plate"))
            return time.monotonic()
        return inject

    def kill(self, node):
        def inject(seconds):
            pid = children(self.up.pid)[node]
            js = self.probe.get(JOINTS)[-1]
            q0, self.kill_stamp_ns = np.array(js.position[:6]), tr.stamp_ns(js.header.stamp)
            os.kill(pid, signal.SIGKILL)
            t = time.monotonic()
            self.kill_t_wall = time.time()
            self.blind = []
            for _ in range(int(seconds / DT)):
                time.sleep(DT)
                self.blind.append(float(np.abs(np.array(self.probe.get(JOINTS)[-1].position[:6]) - q0).max()))
            return t
        return inject


def respawn_timeline(logs: Path, node: str, kill_wall: float) -> dict:
    """Seconds after the kill: process start (launcher), model loaded and node started (its log)."""
    text = (logs / f"{node}.log").read_text()
    stamps = [float(m) for m in re.findall(r"\[(\d+\.\d+)\] \[[^\]]+\]: loaded ", text)]
    started = [float(m) for m in re.findall(r"\[(\d+\.\d+)\] \[[^\]]+\]: \w+ started", text)]
    after = lambda xs: next((round(x - kill_wall, 2) for x in xs if x > kill_wall), None)  # noqa: E731
    return {"model_loaded_s": after(stamps), "node_started_s": after(started)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", default=None, help="checkpoint (default: a random tiny one)")
    ap.add_argument("--out", default=None, help="write the JSON report here")
    ap.add_argument("--kill", default="geometry_node,encoder_node,action_node,camera_node",
                    help="stages to SIGKILL, comma-separated")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="bench_faults_"))
    ckpt = args.ckpt or save_tiny_checkpoint(str(work / "ckpt"), seed=2, action_scale=0.02)
    logs = work / "logs"
    logs.mkdir()
    up = subprocess.Popen([sys.executable, "-m", "mix3d_ros.cli_up", "sim_split", "--checkpoint", ckpt,
                           "--set", "sim_node.max_steps=100000", "--log-dir", str(logs)],
                          stdout=open(work / "up.log", "w"), stderr=subprocess.STDOUT, start_new_session=True)
    rows, t0 = [], time.monotonic()
    try:
        with Probe("bench_faults") as probe:
            b = Bench(probe, up, logs)
            if b.first_chunk_after(time.monotonic(), 300) is None:
                raise SystemExit(f"no chunk within 300 s; logs in {logs}")
            startup = time.monotonic() - t0
            time.sleep(3.0)
            q = np.array([0.0, -0.2, 0.3, 0.0, 0.5, 0.0, 0.02, -0.02])
            names = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate",
                     "left_finger", "right_finger")
            perm = [7, 6, 5, 4, 3, 2, 1, 0]
            cases = [
                ("joint_states NaN", b.flood_joints(lambda k: (names, np.r_[np.nan, q[1:]])), ("action_node", "nonfinite_input")),
                ("joint_states inf", b.flood_joints(lambda k: (names, np.r_[q[:3], np.inf, q[4:]])), ("action_node", "nonfinite_input")),
                ("joint_states 1e6", b.flood_joints(lambda k: (names, np.r_[1e6, q[1:]])), ("action_node", "out_of_limits")),
                ("joint_states missing joint", b.flood_joints(lambda k: (names[:7], q[:7])), ("action_node", "joint_names")),
                ("joint_states renamed joint", b.flood_joints(lambda k: (("base",) + names[1:], q)), ("action_node", "joint_names")),
                ("joint_states reordered", b.flood_joints(lambda k: ([names[i] for i in perm], q[perm])), None),
                ("camera future stamp", b.images(lambda: tr.image_msg(np.zeros((224, 224, 3), np.uint8), time.time_ns() + 3600 * S)),
                 ("camera_node", "future")),
                ("camera size mismatch", b.images(lambda: _cropped()), ("camera_node", "bad_image")),
                ("camera zero size", b.images(lambda: _empty()), ("camera_node", "bad_image")),
                ("camera 4000x4000", b.images(lambda: tr.image_msg(np.zeros((4000, 4000, 3), np.uint8), 0), 1.0),
                 ("camera_node", "oversize")),
                ("instruction 100 kB", b.instruction("put the carrot on the plate " * 3600), ("encoder_node", "instruction_capped")),
            ]
            for name, inject, counted in cases:
                rows.append(b.run_case(name, inject, 3.0, counted))
            for node in filter(None, args.kill.split(",")):
                row = b.run_case(f"SIGKILL {node}", b.kill(node), 3.0, None, kill=node)
                row["blind_motion_rad_per_period"] = [round(x, 4) for x in b.blind]
                row.update(respawn_timeline(logs, node, b.kill_t_wall))
                row["respawned"] = node in children(up.pid)
                rows.append(row)
                time.sleep(3.0)
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGINT)
            try:
                up.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(up.pid, signal.SIGKILL)
    report = {"profile": "sim_split", "checkpoint": str(ckpt), "cores": os.cpu_count(),
              "load_avg_1m": os.getloadavg()[0], "startup_to_first_chunk_s": round(startup, 2), "cases": rows,
              "budget": next((ln.split("INFO mix3d_ros.launcher: ")[-1] for ln in (work / "up.log").read_text().splitlines()
                              if "CPU budget" in ln), None)}
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


def _cropped():
    m = tr.image_msg(np.zeros((224, 224, 3), np.uint8), 0)
    m.height = 112
    return m


def _empty():
    return tr.T(tr.IMAGE)(header=tr.header_msg(0), height=0, width=0, encoding="rgb8", is_bigendian=0,
                          step=0, data=np.zeros(0, np.uint8))


if __name__ == "__main__":
    sys.exit(main())
