"""A policy config is for one robot (PolicyConfig.embodiment): its action names, period and widths
are the embodiment's, a config saved before the field existed is the WidowX, and a checkpoint
names its robot from config.json alone."""
from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
from embodiment_kit import SO101_LIKE

from mix3d_core import contract
from mix3d_core.contract import WIDOWX, WIDOWX_JOINT
from mix3d_core.policy import PolicyConfig
from mix3d_core.policy.checkpoint import CONFIG_FILE, embodiment_of_checkpoint, load_config

SHIPPED = Path(__file__).resolve().parents[3] / "checkpoints" / "mix3d_tiny_gated"


def test_default_is_the_widowx_and_a_preset_takes_another_robot():
    cfg = PolicyConfig.tiny()
    assert cfg.embodiment is WIDOWX and cfg.action_names == contract.EE_ACTION_NAMES
    so = PolicyConfig.tiny(embodiment=SO101_LIKE)
    assert (so.expert.action_dim, so.expert.state_dim, so.action_names) == (6, 6, SO101_LIKE.action_names)
    assert so.control_dt == pytest.approx(1 / 30)
    assert so == cfg.for_embodiment(SO101_LIKE)
    assert PolicyConfig.from_dict(json.loads(json.dumps(so.to_dict()))) == so


def test_fields_that_disagree_with_the_embodiment_are_refused():
    with pytest.raises(ValueError, match=r"PolicyConfig.expert.state_dim is 8, but embodiment 'so101_like' has 6"):
        PolicyConfig.tiny(embodiment=SO101_LIKE, expert_kw={"state_dim": 8})
    with pytest.raises(ValueError, match=r"action_names is \['waist'.*embodiment 'widowx_250s_sim' has \['ee_x'"):
        PolicyConfig.tiny(action_names=contract.JOINT_ACTION_NAMES)
    with pytest.raises(ValueError, match=r"control_dt is 0.1, but embodiment 'widowx_250s_sim' runs at 5 Hz"):
        PolicyConfig.tiny(control_dt=0.1)


def _saved_without_embodiment(tmp_path, cfg: PolicyConfig) -> Path:
    d = tmp_path / "old"
    d.mkdir()
    raw = cfg.to_dict() | {"format": "mix3d-policy", "version": 1}
    raw.pop("embodiment")
    (d / CONFIG_FILE).write_text(json.dumps(raw))
    return d


def test_an_old_config_loads_as_the_widowx_otherwise_unchanged(tmp_path):
    old = tmp_path / "shipped"
    old.mkdir()
    shutil.copy(SHIPPED / CONFIG_FILE, old / CONFIG_FILE)
    assert "embodiment" not in json.loads((old / CONFIG_FILE).read_text())
    cfg = load_config(old)
    assert cfg.embodiment == WIDOWX and embodiment_of_checkpoint(SHIPPED) == WIDOWX
    raw = json.loads((old / CONFIG_FILE).read_text())
    assert {k: v for k, v in cfg.to_dict().items() if k != "embodiment" and k in raw} == \
        {k: v for k, v in raw.items() if k not in ("format", "version")}
    # a joint-position policy saved before the field is the joint-space WidowX
    joint = PolicyConfig.tiny(embodiment=WIDOWX_JOINT)
    assert load_config(_saved_without_embodiment(tmp_path, joint)) == joint


def test_a_saved_config_keeps_its_robot(tmp_path):
    d = tmp_path / "so"
    d.mkdir()
    cfg = PolicyConfig.tiny(embodiment=SO101_LIKE)
    (d / CONFIG_FILE).write_text(json.dumps(cfg.to_dict() | {"format": "mix3d-policy", "version": 1}))
    assert embodiment_of_checkpoint(d) == SO101_LIKE and load_config(d) == cfg
    bad = cfg.to_dict() | {"format": "mix3d-policy", "version": 1}
    bad["embodiment"] = replace(SO101_LIKE, control_hz=10.0).to_dict()
    (d / CONFIG_FILE).write_text(json.dumps(bad))
    with pytest.raises(ValueError, match=r"invalid policy config .*control_dt is 0.0333.*runs at 10 Hz"):
        load_config(d)
