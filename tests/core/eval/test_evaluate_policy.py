"""`evaluate` on an untrained (random-init) tiny VLA policy reports near-zero success."""
import pytest
import torch

from mix3d_core.eval.adapters import VLAPolicyAdapter
from mix3d_core.eval.chunking import ExecutionConfig
from mix3d_core.eval.evaluate import evaluate
from mix3d_core.policy import PolicyConfig, VLAPolicy

sim_env = pytest.importorskip("sim_bridge.env")
from sim_bridge.config import SimConfig  # noqa: E402

pytestmark = pytest.mark.slow


def test_untrained_policy_near_zero(tmp_path):
    torch.manual_seed(0)
    policy = VLAPolicy(PolicyConfig.tiny(fusion="gated", expert_kw={"horizon": 8}))
    env = sim_env.SimEnv(SimConfig(image_width=112, image_height=112, render_depth=False, max_steps=30))
    adapter = VLAPolicyAdapter(policy)
    summary = evaluate(env, adapter, ["carrot_on_plate", "stack_blocks"], episodes=2, seed_base=7000,
                       execution=ExecutionConfig(execute_steps=4), out_dir=tmp_path, progress=False)
    assert summary["episodes"] == 4
    assert sum(t["successes"] for t in summary["tasks"].values()) <= 1
    assert summary["mean_latency_ms"] > 0 and len(adapter.latencies_s) >= 4 * (30 // 4)
    # the same seeds give the same rollouts (seeded sampler noise per episode)
    again = evaluate(env, VLAPolicyAdapter(policy), ["carrot_on_plate"], episodes=1, seed_base=7000,
                     execution=ExecutionConfig(execute_steps=4), progress=False)
    first = next(e for e in summary["per_episode"] if e["task"] == "carrot_on_plate")
    assert again["per_episode"][0]["steps"] == first["steps"]
