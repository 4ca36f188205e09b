"""What the CPU latency benchmarks (`bench_model`, `bench_fusion_schemes`) share: the
--threads / --repeats command line, one observation at the policy's input size and the median
wall-clock timer."""
from __future__ import annotations

import argparse
import logging
import statistics
import time

import torch


def parse_cpu_args(description: str, repeats: int) -> argparse.Namespace:
    """--threads (default 1) and --repeats (default `repeats`); sets torch's thread count and keeps
    the log quiet, so only the JSON result reaches stdout."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=repeats)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    logging.basicConfig(level=logging.ERROR)
    return args


def tiny_obs(config) -> dict:
    """One random observation shaped for `config` (a PolicyConfig): its views at its image size."""
    size = config.image_size
    return {"images": torch.rand(1, config.num_views, 3, size, size),  # [1, V, 3, H, W]
            "instruction": ["pick up the red cube"], "state": torch.randn(1, config.expert.state_dim)}


def call_ms(fn) -> float:
    """One timed call of `fn`, in ms (no warm-up)."""
    t = time.perf_counter()
    fn()
    return (time.perf_counter() - t) * 1000.0


def median_ms(fn, repeats: int) -> float:
    """Median of `repeats` timed calls of `fn`, in ms, after one untimed warm-up call."""
    fn()
    return statistics.median(call_ms(fn) for _ in range(repeats))
