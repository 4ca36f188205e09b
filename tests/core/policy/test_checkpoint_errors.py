"""Corrupt checkpoint configs fail with one error that names the field (issue 22, defect 8)."""
from __future__ import annotations

import json

import pytest

from mix3d_core.policy import PolicyConfig
from mix3d_core.policy.checkpoint import CONFIG_FILE, FORMAT, VERSION, load_config


def _write(tmp_path, cfg: dict):
    (tmp_path / CONFIG_FILE).write_text(json.dumps({**cfg, "format": FORMAT, "version": VERSION}))
    return tmp_path


def _good() -> dict:
    return json.loads(json.dumps(PolicyConfig.tiny().to_dict()))


def test_good_config_round_trips(tmp_path):
    assert load_config(_write(tmp_path, _good())) == PolicyConfig.tiny()


@pytest.mark.parametrize("edit, words", [
    (lambda d: d["expert"].update(horizon="sixteen"), '"expert.horizon": expected int, got "sixteen"'),
    (lambda d: d.update(image_size=112.5), '"image_size": expected int, got 112.5'),
    (lambda d: d.update(vggt_trainable="yes"), '"vggt_trainable": expected bool, got "yes"'),
    (lambda d: d["expert"].update(horizon=True), '"expert.horizon": expected int, got true'),
    (lambda d: d.pop("expert"), "lacks the section(s) ['expert']"),
    (lambda d: d.update(colour="red"), "unknown field(s) ['colour']"),
    (lambda d: d["expert"].update(depth=3), "unknown field(s) ['expert.depth']"),
    (lambda d: d.update(fusion="nope"), "fusion 'nope' unknown"),
])
def test_bad_fields_are_named(tmp_path, edit, words):
    d = _good()
    edit(d)
    with pytest.raises(ValueError) as info:
        load_config(_write(tmp_path, d))
    assert words in str(info.value) and CONFIG_FILE in str(info.value)


def test_invalid_json_is_one_clear_error(tmp_path):
    (tmp_path / CONFIG_FILE).write_text('{"format": "mix3d-policy", ')
    with pytest.raises(ValueError, match="is not valid JSON"):
        load_config(tmp_path)
