"""Training throughput of the tiny preset on CPU (one JSON object on stdout).

Figures: samples/s and the fraction of step time spent waiting for the DataLoader, for the
configured input pipeline (workers + prefetch) and, as the in-run baseline, for loading in the
training process (num_workers=0); peak RSS of the trainer and of its loader workers. Goal: data
wait < 10% of step time with workers.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import resource
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from mix3d_core.procfs import child_pids, rss_mb  # noqa: E402  (after the thread default)


class TreeRss:
    """Peak summed RSS of this process and its DataLoader workers, sampled every 50 ms."""

    def __init__(self) -> None:
        self.peak = 0.0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        me = os.getpid()
        while not self._stop.wait(0.05):
            self.peak = max(self.peak, rss_mb(me) + sum(rss_mb(c) for c in child_pids(me)))

    def __enter__(self) -> "TreeRss":
        self._t.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join()


def _run(bags: Path, out: Path, steps: int, workers: int, batch: int) -> dict:
    import torch

    from mix3d_core.data import collate
    from mix3d_core.train.config import load_config
    from mix3d_core.train.run import build_datasets, build_policy, fit_normalizers
    from mix3d_core.train.trainer import Trainer

    cfg = load_config("tiny", overrides={
        "data": str(bags), "out": str(out), "max_steps": steps, "batch_size": batch,
        "num_workers": workers, "val_every": 10_000, "val_batches": 1, "log_every": steps,
        "save_every": 10_000, "warmup_steps": 2})
    torch.manual_seed(0)
    policy = build_policy(cfg)
    train_ds, val_ds = build_datasets(cfg, policy.config)
    fit_normalizers(policy, train_ds)
    trainer = Trainer(cfg, policy, train_ds, None, collate_fn=collate)
    t0 = time.perf_counter()
    res = trainer.fit()
    return {"num_workers": workers, "steps": res.step, "batch_size": batch,
            "samples_per_s": round(res.samples_per_s, 2),
            "data_wait_fraction": round(res.data_wait_fraction, 4),
            "wall_s_incl_checkpoint": round(time.perf_counter() - t0, 2)}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=25)
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=6)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    import torch

    from mix3d_core.data.synthetic import write_episode

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    with tempfile.TemporaryDirectory() as tmp:
        bags = Path(tmp) / "bags"
        # camera frames at the sim's default 224 px, so decoding + resizing is realistic
        for i in range(args.episodes):
            write_episode(bags, f"ep{i}", steps=12, hw=(224, 224), seed=i)
        with TreeRss() as rss0:
            base = _run(bags, Path(tmp) / "ck0", args.steps, 0, args.batch_size)
        with TreeRss() as rss1:
            piped = _run(bags, Path(tmp) / "ck1", args.steps, args.workers, args.batch_size)
    self_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({
        "preset": "tiny", "device": "cpu", "torch_threads": torch.get_num_threads(),
        "samples_per_s": piped["samples_per_s"],
        "data_wait_fraction": piped["data_wait_fraction"],
        "data_wait_goal": 0.10,
        "data_wait_ok": piped["data_wait_fraction"] < 0.10,
        "baseline_no_workers": base,
        "with_workers": piped,
        "throughput_ratio_vs_no_workers": round(piped["samples_per_s"] / max(base["samples_per_s"], 1e-9), 3),
        "data_wait_ratio_vs_no_workers": round(
            piped["data_wait_fraction"] / max(base["data_wait_fraction"], 1e-9), 3),
        "peak_rss_trainer_mb": round(self_rss, 1),
        "peak_rss_with_workers_mb": round(rss1.peak, 1),
        "peak_rss_no_workers_mb": round(rss0.peak, 1),
    }, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
