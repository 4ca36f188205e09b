"""`evaluate` on a policy wrapping the scripted expert reports the expert's own success."""
import json

import pytest

from mix3d_core.eval.adapters import ExpertChunkPolicy
from mix3d_core.eval.chunking import ExecutionConfig
from mix3d_core.eval.evaluate import check_held_out, episode_seeds, evaluate

sim_env = pytest.importorskip("sim_bridge.env")
from sim_bridge.config import SimConfig  # noqa: E402
from sim_bridge.expert import run_expert_episode  # noqa: E402

pytestmark = pytest.mark.slow
TASKS = ["carrot_on_plate", "stack_blocks"]


def test_expert_success_matches_direct_rollouts(tmp_path):
    env = sim_env.SimEnv(SimConfig(render=False))
    summary = evaluate(env, ExpertChunkPolicy(env), TASKS, episodes=3, seed_base=500,
                       execution=ExecutionConfig(), out_dir=tmp_path, label="expert", progress=False)
    for i, task in enumerate(TASKS):
        direct = [run_expert_episode(env, task, s) for s in episode_seeds(i, 3, 500)]
        got = summary["tasks"][task]
        assert got["successes"] == sum(ok for ok, _ in direct)
        assert got["mean_episode_length"] == pytest.approx(sum(n for _, n in direct) / 3)
        lo, hi = got["ci95"]
        assert lo <= got["success_rate"] <= hi
    on_disk = json.loads((tmp_path / "eval.json").read_text())
    assert on_disk["mean_success_rate"] == summary["mean_success_rate"]
    assert "| carrot_on_plate |" in (tmp_path / "eval.md").read_text()


def test_seeds_are_disjoint_and_held_out():
    a, b = episode_seeds(0, 50, 1000), episode_seeds(1, 50, 1000)
    assert not set(a) & set(b)
    with pytest.raises(ValueError, match="overlap"):
        check_held_out(a, training_seeds=[1003])
    check_held_out(a, training_seeds=list(range(0, 999)))
