"""Bag recording and dataset read throughput (prints one JSON object).

* raw:       dd-style sequential write of the same byte count to the same directory (+ fsync)
* bulk:      EpisodeBagWriter writing pre-serialized CDR (the recorder's path) as fast as it can
* bulk_obj:  the same mix from message objects (the in-process collector's path: serialize too)
* realtime:  2 x 224x224 RGB at 10 Hz + joint states at 50 Hz, paced by a producer thread into a
             bounded queue; dropped = messages that found the queue full
* dataset:   random-order training samples/s (2 views, 224x224, T=16) from a small corpus
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from mix3d_core.data import BagDataset, DatasetConfig, EpisodeBagWriter, synthetic
from mix3d_core import contract
from mix3d_core.contract import mix3d_typestore


def _fsync_dir(path: Path) -> None:
    for f in path.rglob("*"):
        if f.is_file():
            with f.open("rb") as fh:
                os.fsync(fh.fileno())


def raw_write(path: Path, total: int, block: int = 1 << 20) -> float:
    buf = os.urandom(block)
    t0 = time.perf_counter()
    with path.open("wb") as f:
        for _ in range(total // block):
            f.write(buf)
        f.flush()
        os.fsync(f.fileno())
    return total / (time.perf_counter() - t0) / 1e6


def _mix(n_frames: int):
    """(topic, msgtype, msg) for n_frames camera frames (2 views) + 5 joint states per frame."""
    obs = synthetic.observation(0, hw=(224, 224))
    img = {c: contract.image_msg(obs.images[c], 0) for c in contract.DEFAULT_CAMERAS}
    js = contract.joint_state_msg(synthetic.JOINT_NAMES, obs.joint_positions, obs.joint_velocities, 0)
    for i in range(n_frames):
        for c in contract.DEFAULT_CAMERAS:
            yield contract.image_topic(c), contract.IMAGE, img[c], i * 100_000_000
        for k in range(5):
            yield contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, js, i * 100_000_000 + k * 20_000_000


def bulk_write(root: Path, n_frames: int, serialized: bool) -> tuple[float, int]:
    ts = mix3d_typestore()
    items = [(t, m, ts.serialize_cdr(o, m).tobytes() if serialized else o, s) for t, m, o, s in _mix(n_frames)]
    nbytes = sum(len(ts.serialize_cdr(o, m)) for _, m, o, _ in _mix(1)) * n_frames
    t0 = time.perf_counter()
    w = EpisodeBagWriter(root, f"bulk_{int(serialized)}")
    for topic, msgtype, msg, stamp in items:
        w.write(topic, msgtype, msg, stamp)
    w.close()
    _fsync_dir(w.path)
    return nbytes / (time.perf_counter() - t0) / 1e6, nbytes


def realtime(root: Path, seconds: float) -> dict:
    ts = mix3d_typestore()
    q: queue.Queue = queue.Queue(maxsize=64)
    dropped = [0]
    sent = [0]
    obs = synthetic.observation(0, hw=(224, 224))
    img = {c: ts.serialize_cdr(contract.image_msg(obs.images[c], 0), contract.IMAGE).tobytes() for c in contract.DEFAULT_CAMERAS}
    js = ts.serialize_cdr(contract.joint_state_msg(synthetic.JOINT_NAMES, obs.joint_positions, None, 0),
                          contract.JOINT_STATE).tobytes()

    def produce():
        t0 = time.perf_counter()
        for k in range(int(seconds * 50)):
            time.sleep(max(0.0, t0 + k / 50 - time.perf_counter()))
            batch = [(contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, js)]
            if k % 5 == 0:
                batch += [(contract.image_topic(c), contract.IMAGE, img[c]) for c in contract.DEFAULT_CAMERAS]
            for item in batch:
                sent[0] += 1
                try:
                    q.put_nowait((*item, time.time_ns()))
                except queue.Full:
                    dropped[0] += 1
        q.put(None)

    w = EpisodeBagWriter(root, "realtime")
    th = threading.Thread(target=produce)
    t0 = time.perf_counter()
    th.start()
    written = 0
    while (item := q.get()) is not None:
        w.write(*item)
        written += len(item[2])
    w.close()
    th.join()
    return {"messages_sent": sent[0], "dropped": dropped[0], "MB_per_s": written / (time.perf_counter() - t0) / 1e6}


def dataset_read(root: Path, episodes: int, steps: int, samples: int) -> float:
    for e in range(episodes):
        synthetic.write_episode(root, f"ep{e}", steps=steps, hw=(224, 224))
    ds = BagDataset(root, DatasetConfig(image_size=(224, 224), chunk_len=16))
    order = np.random.default_rng(0).permutation(len(ds))[:samples]
    t0 = time.perf_counter()
    for i in order:
        ds[int(i)]
    return len(order) / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default=None, help="directory on the disk to test (default: a temp dir)")
    ap.add_argument("--frames", type=int, default=400, help="camera frames for the bulk write")
    ap.add_argument("--seconds", type=float, default=5.0, help="duration of the real-time recording")
    a = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_bags_", dir=a.dir))
    try:
        bulk_cdr, nbytes = bulk_write(root, a.frames, serialized=True)
        bulk_obj, _ = bulk_write(root, a.frames, serialized=False)
        raw = raw_write(root / "raw.bin", nbytes)
        rt = realtime(root, a.seconds)
        sps = dataset_read(root / "corpus", episodes=4, steps=25, samples=100)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    print(json.dumps({
        "bytes_written": nbytes,
        "raw_write_MB_per_s": round(raw, 1),
        "bag_bulk_cdr_MB_per_s": round(bulk_cdr, 1),
        "bag_bulk_cdr_vs_raw": round(bulk_cdr / raw, 3),
        "bag_bulk_objects_MB_per_s": round(bulk_obj, 1),
        "bag_bulk_objects_vs_raw": round(bulk_obj / raw, 3),
        "goal_vs_raw": 0.5,
        "realtime_2x224_rgb_10hz_joints_50hz": {k: round(v, 2) if isinstance(v, float) else v for k, v in rt.items()},
        "dataset_samples_per_s": round(sps, 1),
    }))


if __name__ == "__main__":
    main()
