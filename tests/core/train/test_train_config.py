"""Training config files, presets and overrides: bad keys/values are errors that name them."""
from __future__ import annotations

import json

import pytest

from mix3d_core.cli.main import main as mix3d
from mix3d_core.train.config import ConfigError, TrainConfig, load_config, parse_set


def test_presets_follow_the_paper_ratio():
    full, tiny = TrainConfig.full(), TrainConfig.tiny()
    assert (full.lr_mllm, full.lr_expert, full.batch_size, full.max_steps) == (1e-5, 1e-4, 16, 60000)
    assert tiny.lr_expert / tiny.lr_mllm > 1 and tiny.preset == "tiny"


def test_layers_files_then_overrides(tmp_path):
    y = tmp_path / "a.yaml"
    y.write_text("batch_size: 3\nlr_expert: 2.0e-4\npolicy: {style: pi}\n")
    j = tmp_path / "b.json"
    j.write_text(json.dumps({"batch_size": 5}))
    cfg = load_config("tiny", files=[y, j], overrides=parse_set(
        ["max_steps=7", "betas=[0.8, 0.9]", "policy.sparse_k=1", "precision=fp32"]))
    assert (cfg.batch_size, cfg.lr_expert, cfg.max_steps, cfg.betas) == (5, 2e-4, 7, (0.8, 0.9))
    assert (cfg.policy.style, cfg.policy.sparse_k, cfg.precision) == ("pi", 1, "fp32")
    assert cfg.policy.expert.num_layers == 2  # the preset derives the pi-style depth from the style


@pytest.mark.parametrize("item, needle", [
    ("lr_mlm=1e-4", "lr_mllm"),                # unknown key -> names it and suggests the real one
    ("max_steps=abc", "max_steps='abc'"),      # wrong type
    ("max_steps=2.5", "max_steps=2.5"),
    ("precision=fp8", "precision"),            # invalid choice
    ("batch_size=0", "batch_size"),            # out of range
    ("betas=[0.9]", "betas"),
    ("nonsense", "key=value"),
])
def test_bad_override_names_the_key(item, needle):
    with pytest.raises(ConfigError, match=needle.replace("[", r"\[").replace(".", r"\.")):
        load_config("tiny", overrides=parse_set([item]))


def test_bad_file_key_names_file_and_key(tmp_path):
    y = tmp_path / "bad.yaml"
    y.write_text("warmup: 3\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*'warmup'"):
        load_config("tiny", files=[y])
    with pytest.raises(ConfigError, match="unknown training preset 'huge'"):
        load_config("huge")
    with pytest.raises(ConfigError, match="does not exist"):
        load_config("tiny", files=[tmp_path / "missing.yaml"])


def test_cli_reports_bad_key_and_prints_config(capsys):
    assert mix3d(["train", "--set", "batchsize=2"]) == 2
    assert "batchsize" in capsys.readouterr().err
    assert mix3d(["train", "--print-config", "--max-steps", "9", "--time-budget", "1.5"]) == 0
    out = capsys.readouterr().out
    assert "max_steps: 9" in out and "time_budget_min: 1.5" in out


def test_data_is_one_path_or_several(tmp_path, capsys):
    # one folder (the common case, and every train_config.yaml written before lists existed) ...
    assert load_config("tiny", overrides={"data": "runs/demos"}).data == ("runs/demos",)
    # ... or several collections, from a file or --set, trained as one dataset
    y = tmp_path / "d.yaml"
    y.write_text("data: [runs/a, runs/b]\n")
    assert load_config("tiny", files=[y]).data == ("runs/a", "runs/b")
    assert load_config("tiny", overrides=parse_set(["data=[x, y]"])).data == ("x", "y")
    with pytest.raises(ConfigError, match="data=.*path or list of paths"):
        load_config("tiny", overrides=parse_set(["data=[1, 2]"]))
    # the saved config reads back as the same list
    from mix3d_core.train.config import save_config
    cfg = load_config("tiny", overrides={"data": ["a", "b"]})
    save_config(cfg, tmp_path / "saved.yaml")
    assert load_config("tiny", files=[tmp_path / "saved.yaml"]).data == ("a", "b")
    assert mix3d(["train", "--print-config", "--data", "runs/a", "runs/b"]) == 0
    assert "data:\n- runs/a\n- runs/b\n" in capsys.readouterr().out


def test_policy_is_typed_and_set_by_dotted_keys():
    cfg = load_config("tiny", overrides=parse_set(
        ["policy.mllm.model_dir=runs/mllm_v2", "precision=bf16", "freeze_mllm=true", "policy.expert.horizon=8"]))
    assert (cfg.policy.mllm.model_dir, cfg.precision, cfg.freeze_mllm) == ("runs/mllm_v2", "bf16", True)
    assert cfg.policy.expert.horizon == 8 and cfg.fusion == cfg.policy.fusion == "gated"
    # a scheme's needs are data: ae_fusion's class declares its extra context, no name check
    assert load_config("tiny", overrides={"policy.fusion": "ae_fusion"}).policy.expert.extra_cross_attn
    for item, needle in (("policy.mllm.model_dri=x", "did you mean policy.mllm.model_dir"),
                         ("policy.expert.horizon=abc", '"policy.expert.horizon": expected int'),
                         ("policy.stlye=pi", "did you mean policy.style"),
                         ("policy.fusion=nope", "fusion 'nope' unknown")):
        with pytest.raises(ConfigError, match=needle.replace(".", r"\.")):
            load_config("tiny", overrides=parse_set([item]))


def test_train_configs_saved_before_the_typed_policy_still_load(tmp_path):
    # a train_config.yaml as the trainer wrote it with a dict policy (runs/train_v2.sh's runs)
    old = tmp_path / "train_config.yaml"
    vggt = tmp_path / "vggt"
    old.write_text(f"preset: tiny\nfusion: none\nvggt_checkpoint: {vggt}\npolicy:\n  mllm.model_dir: runs/m\n"
                   "  expert_kw: {horizon: 8}\nprecision: bf16\nfreeze_mllm: true\n")
    cfg = load_config("tiny", files=[old])
    assert (cfg.policy.fusion, cfg.policy.vggt_path, cfg.policy.mllm.model_dir) == ("none", str(vggt), "runs/m")
    assert cfg.policy.expert.horizon == 8 and cfg.precision == "bf16"
    # and what the trainer writes now reads back as the same config
    from mix3d_core.train.config import save_config
    save_config(cfg, tmp_path / "new.yaml")
    assert load_config("tiny", files=[tmp_path / "new.yaml"]) == cfg
