"""Closed-loop evaluation over tasks x held-out seeds: the one evaluation loop of the project.

The loop (`run_plan`, `evaluate_episodes`) drives an `EpisodeRunner`, which runs one seeded
episode and returns its `EpisodeResult`. `InProcessRunner` rolls a policy out in an environment
in this process (`evaluate`); `mix3d_ros.graph.graph_eval` supplies a runner that runs each episode
through the live ROS graph. Both get the same plan, seeds, progress, logging and report.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable, Protocol, Sequence

from tqdm import tqdm

from .chunking import ExecutionConfig
from .report import summarize, write_report, write_video
from .rollout import EpisodeResult, run_episode

logger = logging.getLogger(__name__)


class EpisodeRunner(Protocol):
    """Runs one episode of an evaluation plan (episode `index` of the plan, task, seed)."""

    def run_episode(self, task: str, seed: int, index: int, record_video: bool) -> EpisodeResult: ...


class InProcessRunner:
    """A `ChunkPolicy` in an `Environment` of this process (`rollout.run_episode`)."""

    def __init__(self, env, policy, execution: ExecutionConfig, video_camera: str = "primary") -> None:
        self.env, self.policy, self.execution, self.video_camera = env, policy, execution, video_camera

    def run_episode(self, task: str, seed: int, index: int, record_video: bool) -> EpisodeResult:
        return run_episode(self.env, self.policy, task, seed, self.execution,
                           video_camera=self.video_camera if record_video else None)


def episode_seeds(task_index: int, episodes: int, seed_base: int) -> list[int]:
    """Seeds of one task: disjoint blocks per task so no two tasks share a seed."""
    return [seed_base + 10_000 * task_index + i for i in range(episodes)]


def evaluation_plan(tasks: Sequence[str], episodes: int, seed_base: int) -> list[tuple[str, int]]:
    """(task, seed) of every episode: `episodes` held-out seeds per task, task by task."""
    return [(t, s) for i, t in enumerate(tasks) for s in episode_seeds(i, episodes, seed_base)]


def check_held_out(seeds: Sequence[int], training_seeds: Sequence[int] | None) -> None:
    if not training_seeds:
        return
    overlap = sorted(set(seeds) & set(int(s) for s in training_seeds))
    if overlap:
        raise ValueError(f"evaluation seeds overlap the checkpoint's training seeds: {overlap[:10]}"
                         f"{' ...' if len(overlap) > 10 else ''}; choose another --seed-base")


def run_plan(runner: EpisodeRunner, plan: Sequence[tuple[str, int]], *, desc: str = "eval",
             progress: bool = True, record_video: Callable[[int], bool] = lambda index: False,
             on_episode: Callable[[int, EpisodeResult], None] | None = None) -> list[EpisodeResult]:
    """Run the (task, seed) episodes of `plan` in order; `on_episode(index, result)` after each."""
    results: list[EpisodeResult] = []
    with tqdm(plan, desc=desc, unit="ep", disable=not progress) as bar:
        for n, (task, seed) in enumerate(bar):
            r = runner.run_episode(task, seed, n, record_video(n))
            results.append(r)
            bar.set_postfix(task=task[:12], ok=sum(x.success for x in results), done=len(results))
            logger.info("episode task=%s seed=%d success=%s steps=%d", task, seed, r.success, r.steps)
            if on_episode is not None:
                on_episode(n, r)
    return results


def evaluation_summary(results: Sequence[EpisodeResult], *, label: str, execution: ExecutionConfig,
                       seed_base: int, videos: Sequence[str] = ()) -> dict:
    """The report: `report.summarize` plus how chunks were executed, the seed base and the videos."""
    summary = summarize(results, label=label)
    summary["execution"] = {"mode": execution.mode, "execute_steps": execution.execute_steps,
                            "ensemble_decay": execution.ensemble_decay}
    summary["seed_base"] = seed_base
    summary["videos"] = list(videos)
    return summary


def evaluate_episodes(runner: EpisodeRunner, tasks: Sequence[str], episodes: int, seed_base: int, *,
                      execution: ExecutionConfig, label: str = "policy", out_dir: str | Path | None = None,
                      video_episodes: int = 0, training_seeds: Sequence[int] | None = None,
                      progress: bool = True, desc: str | None = None,
                      extras: Callable[[], dict] | None = None) -> dict:
    """Evaluate `runner` on `episodes` held-out seeds per task; returns the summary (with the keys
    of `extras()` added after the last episode) and writes eval.json / eval.md to `out_dir`."""
    plan = evaluation_plan(tasks, episodes, seed_base)
    check_held_out([s for _, s in plan], training_seeds)
    videos: list[str] = []

    def record(n: int) -> bool:  # the first `video_episodes` episodes of every task
        return video_episodes > 0 and (n % episodes if episodes else 0) < video_episodes

    def keep_video(n: int, r: EpisodeResult) -> None:
        if record(n) and out_dir is not None and r.frames:
            videos.append(str(write_video(r.frames, Path(out_dir) / "videos" / f"{r.task}_{r.seed}.mp4")))
        r.frames = []  # the frames are in the video now; a long evaluation must not hold them all

    results = run_plan(runner, plan, desc=desc or f"eval {label}", progress=progress, record_video=record,
                       on_episode=keep_video)
    summary = evaluation_summary(results, label=label, execution=execution, seed_base=seed_base, videos=videos)
    if extras is not None:
        summary.update(extras())
    if out_dir is not None:
        jpath, mpath = write_report(summary, out_dir)
        logger.info("wrote %s and %s", jpath, mpath)
    return summary


def evaluate(env, policy, tasks: Sequence[str], episodes: int, seed_base: int, *,
             execution: ExecutionConfig = ExecutionConfig(), label: str = "policy",
             out_dir: str | Path | None = None, video_episodes: int = 0, video_camera: str = "primary",
             training_seeds: Sequence[int] | None = None, progress: bool = True) -> dict:
    """Roll `policy` (a ChunkPolicy) out in `env` for `episodes` seeds per task, in this process."""
    return evaluate_episodes(InProcessRunner(env, policy, execution, video_camera), tasks, episodes, seed_base,
                             execution=execution, label=label, out_dir=out_dir, video_episodes=video_episodes,
                             training_seeds=training_seeds, progress=progress,
                             extras=(lambda: {"sampling": policy.sampling()}) if hasattr(policy, "sampling") else None)
