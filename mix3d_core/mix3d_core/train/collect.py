"""Expert demonstrations -> episode bags, in-process (no ROS graph).

The environment's scripted expert (the MuJoCo sim's by default) drives it; every control step writes /clock, the
observation (cameras, camera_info, joint states) and the expert's action as a one-step chunk
stamped with that observation, between START/END episode events carrying task, seed and
success; the final observation (after the last action) is written too, as the robot publishes it. Failed
expert episodes are kept (success = false in the END event and in ``metadata.yaml``) so a user
can filter them. The live mode (`mix3d_ros.graph.collect_live`) records the same topics from a real
graph; both take their episode plan from :func:`plan_episodes`.

The environment is found by name (`mix3d_core.envs.load_environment`): this module imports no
robot package.
"""
from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

from tqdm import tqdm

from mix3d_core.contract import Embodiment, embodiment_of_env
from mix3d_core.envs import DEFAULT_ENVIRONMENT, load_environment

from .perturb import PerturbConfig, episode_rng, executed_action

logger = logging.getLogger(__name__)
EPISODE_T0_NS = 1_000_000_000  # bag time of an episode's first observation (sim time 0)
SUMMARY = "collect_summary.json"
ALTERED_STEPS = "altered_steps"  # metadata.yaml custom_data key (with the writer's "mix3d." prefix)


@dataclass(frozen=True)
class EpisodePlan:
    episode_id: str
    task: str
    seed: int


@dataclass(frozen=True)
class EpisodeRecord:
    episode_id: str
    task: str
    seed: int
    success: bool
    steps: int
    path: str


def all_tasks(environment: str = DEFAULT_ENVIRONMENT) -> list[str]:
    return sorted(load_environment(environment).tasks())


def parse_tasks(spec: str, environment: str = DEFAULT_ENVIRONMENT) -> list[str]:
    """``all`` or a comma list of task ids of `environment`; an unknown id is an error naming it."""
    known = all_tasks(environment)
    if spec.strip() == "all":
        return known
    tasks = [t.strip() for t in spec.split(",") if t.strip()]
    if not tasks:
        raise ValueError("--tasks names no task (use 'all' or a comma list)")
    bad = [t for t in tasks if t not in known]
    if bad:
        raise ValueError(f"unknown task(s) {bad}; choose from {known} or 'all'")
    return tasks


def plan_episodes(tasks: list[str], episodes: int, seed: int = 0) -> list[EpisodePlan]:
    """`episodes` per task; seeds seed, seed+1, ... per task, so a task's seed list is stable
    whatever other tasks are collected alongside."""
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    return [EpisodePlan(f"{task}_s{seed + i:05d}", task, seed + i)
            for task in tasks for i in range(episodes)]


def make_env(image_size: int, max_steps: int | None = None, environment: str = DEFAULT_ENVIRONMENT):
    """The collection env: RGB only (the bags hold no depth); max_steps None or 0 = its default."""
    return load_environment(environment).make(image_size=image_size, render_depth=False, max_steps=max_steps or None)


def env_embodiment(env, obs) -> Embodiment:
    """The robot an env records: the embodiment it declares (``env.embodiment``), else the WidowX
    (the MuJoCo sim's arm), seen through the cameras and resolution of its observation `obs`."""
    spec = embodiment_of_env(env)
    sizes = {name: (int(rgb.shape[1]), int(rgb.shape[0])) for name, rgb in obs.images.items()}
    return spec.with_cameras(list(obs.images), sizes) if sizes else spec


def _check_one_source(perturb: PerturbConfig | None, driver) -> None:
    """Kicks and a driver policy both replace the executed action; one collection uses one."""
    if perturb is not None and perturb.enabled and driver is not None:
        raise ValueError("kicks and a driver policy are exclusive: give --perturb-prob or --driver-policy")


def record_episode(env, plan: EpisodePlan, out_dir: Path, writer_cfg=None,
                   perturb: PerturbConfig | None = None, driver=None) -> EpisodeRecord:
    """One expert rollout (`env.scripted_expert()`) written as the bag ``out_dir/<episode_id>``.
    With `perturb` enabled the env executes the expert's action plus sparse kicks while the bag
    keeps the expert's own action as the label (`perturb.py`); with a `driver`
    (`policy_driver.PolicyDriver`) a policy executes some of the steps instead, the label again the
    expert's. metadata.yaml records the settings and how many steps were kicked or driven."""
    from mix3d_core.data import EpisodeBagWriter

    perturb = perturb or PerturbConfig()
    _check_one_source(perturb, driver)
    rng = episode_rng(plan.seed)
    # only a perturbed rollout needs the per-step limits (an env or fake without them records plain)
    limits = env.motion_limits if perturb.enabled else None
    obs = env.reset(plan.task, plan.seed)
    expert = env.scripted_expert()
    expert.reset()
    if driver is not None:
        driver.reset(plan.task, env.instruction, plan.seed)
    success, done, altered, step = False, False, [], 0  # altered: the steps kicked or driven
    with EpisodeBagWriter(out_dir, plan.episode_id, writer_cfg, embodiment=env_embodiment(env, obs)) as w:
        w.meta.update(source="scripted_expert")
        if perturb.enabled:
            w.meta.update(perturb.as_meta())
        if driver is not None:
            w.meta.update(driver.cfg.as_meta(driver.name))
        w.start_episode(EPISODE_T0_NS - 1, task=plan.task, instruction=env.instruction, seed=plan.seed)
        while True:
            # what the robot side publishes per control step: /clock, cameras, joint states
            t = EPISODE_T0_NS + int(round(obs.time * 1e9))
            w.write_clock(t)
            w.write_observation(obs, t)
            if done:  # the final observation (the outcome) has no action
                break
            action = expert.act(obs)  # [7] the label
            w.write_action_chunk(action, t)
            if driver is not None:
                execute, changed = driver.action(step, obs, action, expert)
            else:
                execute, changed = executed_action(action, expert, perturb, rng, limits)
            if changed:
                altered.append(step)
            obs, success, done = env.step(execute)
            step += 1
        if perturb.enabled:
            w.meta.update(perturb_kicked_steps=str(len(altered)))
        if driver is not None:
            w.meta.update(driver_steps=str(len(altered)))
        if perturb.enabled or driver is not None:
            # which control steps executed something other than their label: a training chunk
            # stops there (`episode_index`, `BagDataset.action_window`)
            w.meta.update({ALTERED_STEPS: ",".join(map(str, altered))})
        w.end_episode(t + 1, success=bool(success), steps=env.step_count)
    return EpisodeRecord(plan.episode_id, plan.task, plan.seed, bool(success), env.step_count, str(w.path))


def write_summary(out_dir: Path, records: list[EpisodeRecord], mode: str) -> Path:
    path = Path(out_dir) / SUMMARY
    n_ok = sum(r.success for r in records)
    path.write_text(json.dumps({"mode": mode, "episodes": len(records), "successes": n_ok,
                                "records": [asdict(r) for r in records]}, indent=1))
    return path


def prepare_output(tasks: list[str], episodes: int, out_dir: str | Path, seed: int):
    """(out dir, episode plans) for a collection run; refuses to overwrite episodes already there.
    Shared by the in-process and the live collector."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plans = plan_episodes(tasks, episodes, seed)
    clash = [p.episode_id for p in plans if (out / p.episode_id).exists()]
    if clash:
        raise FileExistsError(f"{out} already holds episode(s) {clash[:3]}; choose another --out or --seed")
    return out, plans


def collect(tasks: list[str], episodes: int, out_dir: str | Path, *, seed: int = 0,
            image_size: int = 224, max_steps: int | None = None,
            environment: str = DEFAULT_ENVIRONMENT,
            perturb: PerturbConfig | None = None, driver=None) -> list[EpisodeRecord]:
    """In-process collection: one env reused across episodes (reset re-seeds everything);
    `perturb` (kicks) or `driver` (a policy in the loop) makes them recovery demonstrations
    (`record_episode`)."""
    _check_one_source(perturb, driver)  # before anything is written
    out, plans = prepare_output(tasks, episodes, out_dir, seed)
    env = make_env(image_size, max_steps, environment)
    records: list[EpisodeRecord] = []
    try:
        bar = tqdm(plans, desc="collect", unit="episode")
        for plan in bar:
            rec = record_episode(env, plan, out, perturb=perturb, driver=driver)
            records.append(rec)
            if not rec.success:
                logger.warning("expert failed %s (seed %d) after %d steps; kept, marked success=false",
                               plan.task, plan.seed, rec.steps)
            bar.set_postfix(success=f"{sum(r.success for r in records)}/{len(records)}")
    finally:
        env.close()
        write_summary(out, records, "in_process")
    return records
