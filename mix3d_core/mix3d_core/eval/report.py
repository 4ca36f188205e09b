"""Aggregate episode results into per-task success rates with 95% intervals; JSON and markdown."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

import numpy as np

from .stats import wilson_interval


def summarize(results: Iterable, *, label: str = "policy") -> dict:
    results = list(results)
    tasks: dict[str, list] = {}
    for r in results:
        tasks.setdefault(r.task, []).append(r)
    per_task = {}
    for task, rs in tasks.items():
        k, n = sum(r.success for r in rs), len(rs)
        lo, hi = wilson_interval(k, n)
        lat = [x for r in rs for x in r.plan_latencies_s]
        per_task[task] = {
            "episodes": n, "successes": k, "success_rate": k / n, "ci95": [lo, hi],
            "mean_episode_length": float(np.mean([r.steps for r in rs])),
            "mean_latency_ms": 1000 * float(np.mean(lat)) if lat else None,
            "seeds": [r.seed for r in rs],
        }
    all_lat = [x for r in results for x in r.plan_latencies_s]
    rates = [v["success_rate"] for v in per_task.values()]
    return {
        "label": label,
        "tasks": per_task,
        "mean_success_rate": float(np.mean(rates)) if rates else 0.0,
        "episodes": len(results),
        "mean_episode_length": float(np.mean([r.steps for r in results])) if results else 0.0,
        "mean_latency_ms": 1000 * float(np.mean(all_lat)) if all_lat else None,
        "p95_latency_ms": 1000 * float(np.percentile(all_lat, 95)) if all_lat else None,
        "wall_s": float(sum(r.wall_s for r in results)),
        "per_episode": [r.to_dict() for r in results],
    }


def markdown_table(summaries: list[dict]) -> str:
    """One column per summary (e.g. gated, none, expert), one row per task, plus the mean."""
    tasks = sorted({t for s in summaries for t in s["tasks"]})
    head = "| task | " + " | ".join(s["label"] for s in summaries) + " |"
    sep = "| --- |" + " --- |" * len(summaries)
    rows = [head, sep]
    for t in tasks:
        cells = []
        for s in summaries:
            v = s["tasks"].get(t)
            cells.append("—" if v is None else
                         f"{100 * v['success_rate']:.0f}% [{100 * v['ci95'][0]:.0f}, {100 * v['ci95'][1]:.0f}] "
                         f"({v['successes']}/{v['episodes']})")
        rows.append(f"| {t} | " + " | ".join(cells) + " |")
    rows.append("| **mean** | " + " | ".join(f"**{100 * s['mean_success_rate']:.1f}%**" for s in summaries) + " |")
    rows.append("| mean episode length | " + " | ".join(f"{s['mean_episode_length']:.1f}" for s in summaries) + " |")
    rows.append("| mean policy latency (ms) | " + " | ".join(
        "—" if s["mean_latency_ms"] is None else f"{s['mean_latency_ms']:.1f}" for s in summaries) + " |")
    return "\n".join(rows) + "\n"


def write_report(summary: dict, out_dir: str | Path) -> tuple[Path, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jpath, mpath = out / "eval.json", out / "eval.md"
    jpath.write_text(json.dumps(summary, indent=2))
    mpath.write_text(f"# Evaluation: {summary['label']}\n\n" + markdown_table([summary]))
    return jpath, mpath


def write_video(frames: list[np.ndarray], path: str | Path, fps: float = 5.0) -> Path:
    """MP4 (H.264, yuv420p, as `mix3d_core.data.video` writes it) of one episode's frames,
    cropped to even sides as yuv420p needs."""
    from mix3d_core.data.video import write_video as encode

    h, w = frames[0].shape[:2]
    encode(Path(path), (f[: h - h % 2, : w - w % 2] for f in frames), fps=max(1, int(round(fps))))
    return Path(path)
