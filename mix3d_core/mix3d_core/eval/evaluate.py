"""In-process closed-loop evaluation over tasks x held-out seeds."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence

from tqdm import tqdm

from .chunking import ExecutionConfig
from .report import summarize, write_report, write_video
from .rollout import run_episode

logger = logging.getLogger(__name__)


def episode_seeds(task_index: int, episodes: int, seed_base: int) -> list[int]:
    """Seeds of one task: disjoint blocks per task so no two tasks share a seed."""
    return [seed_base + 10_000 * task_index + i for i in range(episodes)]


def check_held_out(seeds: Sequence[int], training_seeds: Sequence[int] | None) -> None:
    if not training_seeds:
        return
    overlap = sorted(set(seeds) & set(int(s) for s in training_seeds))
    if overlap:
        raise ValueError(f"evaluation seeds overlap the checkpoint's training seeds: {overlap[:10]}"
                         f"{' ...' if len(overlap) > 10 else ''}; choose another --seed-base")


def evaluate(env, policy, tasks: Sequence[str], episodes: int, seed_base: int, *,
             execution: ExecutionConfig = ExecutionConfig(), label: str = "policy",
             out_dir: str | Path | None = None, video_episodes: int = 0, video_camera: str = "primary",
             training_seeds: Sequence[int] | None = None, progress: bool = True) -> dict:
    """Roll `policy` out for `episodes` seeds per task; returns the summary (and writes it)."""
    plan = [(t, s) for i, t in enumerate(tasks) for s in episode_seeds(i, episodes, seed_base)]
    check_held_out([s for _, s in plan], training_seeds)
    results, videos = [], []
    bar = tqdm(plan, desc=f"eval {label}", unit="ep", disable=not progress)
    for n, (task, seed) in enumerate(bar):
        per_task_index = n % episodes if episodes else 0
        record = video_episodes > 0 and per_task_index < video_episodes
        r = run_episode(env, policy, task, seed, execution, video_camera=video_camera if record else None)
        results.append(r)
        bar.set_postfix(task=task[:12], ok=sum(x.success for x in results), done=len(results))
        logger.info("episode task=%s seed=%d success=%s steps=%d", task, seed, r.success, r.steps)
        if record and out_dir is not None and r.frames:
            videos.append(str(write_video(r.frames, Path(out_dir) / "videos" / f"{task}_{seed}.mp4")))
        r.frames = []
    summary = summarize(results, label=label)
    summary["execution"] = {"mode": execution.mode, "execute_steps": execution.execute_steps,
                            "ensemble_decay": execution.ensemble_decay}
    summary["seed_base"] = seed_base
    summary["videos"] = videos
    if out_dir is not None:
        jpath, mpath = write_report(summary, out_dir)
        logger.info("wrote %s and %s", jpath, mpath)
    return summary
