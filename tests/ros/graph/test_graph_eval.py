"""ROS-graph evaluation: a tiny random checkpoint through sim_node + the split graph, in lockstep.

The report has the in-process report's keys (plus `ros`); the sim executes exactly k steps per
accepted chunk, so an episode of S steps takes ceil(S / k) plans whatever the graph's latency.
"""
from __future__ import annotations

import json
import math

import pytest

from mix3d_core.eval.chunking import ExecutionConfig

pytestmark = [pytest.mark.ros, pytest.mark.slow]
pytest.importorskip("sim_bridge.ros.sim_node")

from mix3d_ros import transport as tr  # noqa: E402
from mix3d_ros.graph.graph_eval import GraphEvalConfig, evaluate_graph  # noqa: E402
from mix3d_ros.graph.graph_tools import Probe, save_tiny_checkpoint  # noqa: E402

STEPS, K = 10, 4


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return save_tiny_checkpoint(str(tmp_path_factory.mktemp("ckpt") / "tiny"), seed=1)


def _in_process(ckpt, out):
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv

    from mix3d_core.eval.adapters import VLAPolicyAdapter
    from mix3d_core.eval.evaluate import evaluate
    from mix3d_core.policy import VLAPolicy

    env = SimEnv(SimConfig(max_steps=STEPS))
    try:
        return evaluate(env, VLAPolicyAdapter(VLAPolicy.from_pretrained(ckpt)), ["stack_blocks"], 2, 1_000_000,
                        execution=ExecutionConfig(execute_steps=K), label="tiny", out_dir=out, progress=False)
    finally:
        env.close()


def test_ros_eval_report_matches_in_process_keys_and_lockstep(ckpt, tmp_path):
    cfg = GraphEvalConfig(ckpt, execution=ExecutionConfig(execute_steps=K), max_steps=STEPS,
                          log_dir=str(tmp_path / "logs"), startup_timeout=120, stall_timeout=60)
    with Probe("eval_stats_probe") as probe:
        probe.listen(tr.STRING, "/sim_node/stats", tr.qos_reliable(10, latched=True))
        ros = evaluate_graph(cfg, ["stack_blocks"], 2, 1_000_000, label="tiny", out_dir=tmp_path / "ros",
                             progress=False)
        assert probe.wait_for(lambda: probe.get("/sim_node/stats"), 10)
        stats = json.loads(probe.get("/sim_node/stats")[-1].data)
    inproc = _in_process(ckpt, tmp_path / "inproc")

    assert set(ros) == set(inproc) | {"ros"}
    assert set(ros["tasks"]) == set(inproc["tasks"]) == {"stack_blocks"}
    assert set(ros["tasks"]["stack_blocks"]) == set(inproc["tasks"]["stack_blocks"])
    assert [set(e) for e in ros["per_episode"]] == [set(e) for e in inproc["per_episode"]]
    assert ros["tasks"]["stack_blocks"]["seeds"] == inproc["tasks"]["stack_blocks"]["seeds"] == [1_000_000, 1_000_001]
    assert ros["execution"] == inproc["execution"] and ros["seed_base"] == inproc["seed_base"]
    assert ros["sampling"] == inproc["sampling"] == {"num_steps": 4, "noise_scale": 1.0}  # the checkpoint's
    assert ros["ros"]["graph"] == "split" and ros["ros"]["executed_steps_per_chunk"] == K
    on_disk = json.loads((tmp_path / "ros" / "eval.json").read_text())
    assert on_disk["tasks"] == ros["tasks"] and (tmp_path / "ros" / "eval.md").is_file()

    # lockstep: every episode runs to its step limit, one plan (accepted chunk) per K steps
    plans = math.ceil(STEPS / K)
    for ep in ros["per_episode"]:
        assert ep["steps"] == STEPS and ep["mean_latency_ms"] is not None and ep["mean_latency_ms"] > 0
    assert stats["accepted"] == 2 * plans, stats
    assert stats["ticks_executed"] == 2 * STEPS and stats["ticks_held"] == 0, stats
    assert 0 < ros["mean_latency_ms"] < 30_000


def test_ros_eval_rejects_what_it_cannot_run(ckpt, tmp_path):
    with pytest.raises(ValueError, match="open loop"):
        GraphEvalConfig(ckpt, execution=ExecutionConfig(mode="ensemble"))
    with pytest.raises(FileNotFoundError, match="nope"):
        GraphEvalConfig(str(tmp_path / "nope"))
    with pytest.raises(ValueError, match="graph"):
        GraphEvalConfig(ckpt, graph="three_nodes")


def test_cli_eval_mode_ros_refuses_the_expert_and_ensembling(ckpt, tmp_path):
    import subprocess
    import sys

    base = [sys.executable, "-m", "mix3d_core.cli.main", "eval", "--mode", "ros", "--out", str(tmp_path)]
    for extra, needle in ((["--expert"], "needs --ckpt"), (["--ckpt", ckpt, "--execution", "ensemble"], "open-loop"),
                          (["--ckpt", str(tmp_path / "nope")], "nope")):
        proc = subprocess.run(base + extra, capture_output=True, text=True, timeout=60)
        assert proc.returncode != 0 and needle in proc.stderr, proc.stderr


def test_stalled_episode_is_retried_then_reported(ckpt, tmp_path):
    # a stall timeout far below one plan's latency: every attempt "stalls"
    cfg = GraphEvalConfig(ckpt, max_steps=STEPS, stall_timeout=0.05, stall_retries=1,
                          record_dir=str(tmp_path / "bags"), log_dir=str(tmp_path / "logs"))
    from mix3d_ros.graph.graph_eval import run_plan

    with pytest.raises(TimeoutError, match="no new observation or action chunk"):
        run_plan(cfg, [("stack_blocks", 5)])
    # the restarted attempt's bag is removed, the final (unfinished) one is kept for inspection
    # (under heavy CPU load the recorder may not have opened the final one within the 0.05 s
    # stall, hence <= 1; two bags would mean the first attempt's was not removed)
    bags = tmp_path / "bags"
    assert len(list(bags.iterdir()) if bags.exists() else []) <= 1


def test_cli_eval_mode_ros_calls_the_graph_evaluator_in_process(ckpt, tmp_path, monkeypatch, capsys):
    # `mix3d eval --mode ros` reaches mix3d_ros through the `mix3d.eval_modes` entry point and calls
    # it directly (no child process, no rebuilt argv); the graph itself is covered above
    from importlib.metadata import entry_points

    from mix3d_core.cli.main import main
    from mix3d_ros.graph import graph_eval

    assert entry_points(group="mix3d.eval_modes")["ros"].load() is graph_eval.run_from_cli
    seen = {}

    def fake_evaluate_graph(cfg, tasks, episodes, seed_base, *, label, out_dir, training_seeds):
        seen.update(cfg=cfg, tasks=tasks, episodes=episodes, seed_base=seed_base, label=label)
        (tmp_path / "eval.md").write_text("| report |")
        return {"mean_success_rate": 0.5, "episodes": episodes * len(tasks)}

    monkeypatch.setattr(graph_eval, "evaluate_graph", fake_evaluate_graph)
    rc = main(["eval", "--mode", "ros", "--ckpt", ckpt, "--tasks", "stack_blocks", "--episodes", "2",
               "--seed-base", "5000", "--out", str(tmp_path), "--graph", "policy_node", "--execute-steps", "3",
               "--num-steps", "2", "--noise-scale", "0.25", "--label", "x"])
    assert rc == 0 and "| report |" in capsys.readouterr().out
    cfg = seen["cfg"]
    assert (cfg.graph, cfg.execution.execute_steps, cfg.num_steps, cfg.noise_scale) == ("policy_node", 3, 2, 0.25)
    assert (seen["tasks"], seen["episodes"], seen["seed_base"], seen["label"]) == (["stack_blocks"], 2, 5000, "x")


def test_the_graph_executes_the_checkpoints_k_unless_told_otherwise(ckpt, tmp_path):
    # what the sim_node is told to execute per chunk (`sim_node.execute_steps`), no processes started
    import shutil

    from mix3d_core.policy.checkpoint import set_sampling
    from mix3d_ros.graph.graph_eval import GraphEvaluation

    tuned = tmp_path / "tuned"
    shutil.copytree(ckpt, tuned)
    set_sampling(tuned, execute_steps=3)

    def k(path, execution=ExecutionConfig()):
        ev = GraphEvaluation(GraphEvalConfig(str(path), execution=execution, log_dir=str(tmp_path / "logs")))
        sim = next(p for p in ev.profile("stack_blocks", 0).processes if p.name == "sim_node")
        return sim.params["execute_steps"], ev.execution.execute_steps  # told to the sim, reported

    assert k(ckpt)[0] != 3
    assert k(tuned) == (3, 3)
    assert k(tuned, ExecutionConfig(execute_steps=2)) == (2, 2)  # an explicit k wins
