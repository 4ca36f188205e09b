"""`mix3d set-sampling`: a checkpoint's default flow-noise scale, denoising steps and executed
steps per chunk are rewritten in its config.json (weights untouched), the loaded policy samples
with them, `mix3d eval` re-plans with the stored k unless told otherwise, and a bad value changes
nothing."""
from __future__ import annotations

import hashlib
import json

import pytest
import torch

from mix3d_core.cli.main import EXIT_BAD_INPUT, main
from mix3d_core.policy import VLAPolicy
from mix3d_core.policy.checkpoint import CONFIG_FILE, WEIGHTS_FILE, load_config, set_sampling
from tiny_policy_kit import H, make_batch, make_policy, obs_of


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "tiny"
    make_policy("gated", seed=2).save_pretrained(str(path))
    return path


def _digest(p):
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_set_sampling_rewrites_the_config_and_the_policy_samples_with_it(saved, capsys):
    before, weights = load_config(saved), _digest(saved / WEIGHTS_FILE)
    assert before.expert.noise_scale == 1.0
    assert main(["set-sampling", str(saved), "--noise-scale", "0", "--num-steps", "6"]) == 0
    assert "expert.noise_scale 1.0 -> 0.0" in capsys.readouterr().out
    after = load_config(saved)
    assert (after.expert.noise_scale, after.expert.num_inference_steps) == (0.0, 6)
    # nothing else changed, weights included
    assert after.to_dict() | {"expert": None} == before.to_dict() | {"expert": None}
    assert {k: v for k, v in after.expert.to_dict().items() if k not in ("noise_scale", "num_inference_steps")} == \
        {k: v for k, v in before.expert.to_dict().items() if k not in ("noise_scale", "num_inference_steps")}
    assert _digest(saved / WEIGHTS_FILE) == weights
    # the loaded policy starts from the prior's mean: two noise draws, one chunk
    policy = VLAPolicy.from_pretrained(str(saved))
    obs = obs_of(make_batch(seed=3, b=1))
    a = policy.sample_actions(obs, noise=torch.randn(1, H, 7))
    b = policy.sample_actions(obs, noise=torch.randn(1, H, 7))
    torch.testing.assert_close(a, b)
    c = policy.sample_actions(obs, noise=torch.randn(1, H, 7), noise_scale=1.0)  # an override still samples
    assert not torch.allclose(a, c)


def test_bad_sampling_values_change_nothing(saved, capsys):
    text = (saved / CONFIG_FILE).read_text()
    assert main(["set-sampling", str(saved), "--noise-scale", "-1"]) == EXIT_BAD_INPUT
    assert "noise_scale" in capsys.readouterr().err
    assert main(["set-sampling", str(saved), "--num-steps", "0"]) == EXIT_BAD_INPUT
    assert "num_inference_steps" in capsys.readouterr().err
    assert (saved / CONFIG_FILE).read_text() == text
    with pytest.raises(ValueError, match="nothing to set"):
        set_sampling(saved)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        set_sampling(saved.parent / "missing", noise_scale=0.5)


@pytest.fixture
def fresh(tmp_path):
    path = tmp_path / "tiny"
    make_policy("gated", seed=2).save_pretrained(str(path))
    return path


def test_executed_steps_are_stored_and_out_of_range_values_change_nothing(fresh, capsys):
    assert load_config(fresh).expert.execute_steps is None  # T // 2 until tuned
    assert main(["set-sampling", str(fresh), "--execute-steps", "3"]) == 0
    assert "expert.execute_steps None -> 3" in capsys.readouterr().out
    assert load_config(fresh).expert.execute_steps == 3
    text = (fresh / CONFIG_FILE).read_text()
    for bad in ("0", str(H + 1)):  # k runs from 1 to the chunk's T
        assert main(["set-sampling", str(fresh), "--execute-steps", bad]) == EXIT_BAD_INPUT
        assert "execute_steps" in capsys.readouterr().err
    assert (fresh / CONFIG_FILE).read_text() == text
    # a config saved before the field existed loads with the executor's default
    raw = json.loads(text)
    del raw["expert"]["execute_steps"]
    (fresh / CONFIG_FILE).write_text(json.dumps(raw))
    assert load_config(fresh).expert.execute_steps is None


def test_eval_runs_the_checkpoints_executed_steps_unless_told_otherwise(fresh, tmp_path, monkeypatch):
    pytest.importorskip("sim_bridge.env")
    import mix3d_core.eval.evaluate as evaluate_module

    seen = []

    def fake_evaluate(env, policy, tasks, episodes, seed_base, *, execution, out_dir, **kw):
        seen.append(execution.execute_steps)
        (tmp_path / "out").mkdir(exist_ok=True)
        (tmp_path / "out" / "eval.md").write_text("| report |")
        return {"mean_success_rate": 0.0, "episodes": episodes}

    monkeypatch.setattr(evaluate_module, "evaluate", fake_evaluate)
    argv = ["eval", "--ckpt", str(fresh), "--tasks", "stack_blocks", "--episodes", "1", "--out", str(tmp_path / "out")]
    assert main(argv) == 0                                   # no k anywhere: the executor's T // 2
    assert main(["set-sampling", str(fresh), "--execute-steps", "3"]) == 0
    assert main(argv) == 0                                   # the checkpoint's k
    assert main(argv + ["--execute-steps", "2"]) == 0        # an explicit k wins
    assert seen == [None, 3, 2]
