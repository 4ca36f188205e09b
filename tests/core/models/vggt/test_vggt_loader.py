"""load_vggt / save_vggt round trips on a tiny model saved by the test itself."""
from __future__ import annotations

import json
import logging
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from mix3d_core.models.vggt import VGGT, VGGTConfig, load_vggt, save_vggt


def _assert_same_state(a: torch.nn.Module, b: torch.nn.Module) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k


def _state(model: VGGT) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone().contiguous() for k, v in model.state_dict().items()}


def test_safetensors_roundtrip_with_config(tiny_vggt: VGGT, tmp_path: Path) -> None:
    save_vggt(tiny_vggt, tmp_path)
    assert (tmp_path / "model.safetensors").is_file() and (tmp_path / "config.json").is_file()
    loaded = load_vggt(tmp_path)
    assert loaded.config == VGGTConfig.tiny()
    assert not loaded.training
    _assert_same_state(tiny_vggt, loaded)
    # buffers rebuilt after the meta-device build, so the forward is identical too
    x = torch.rand(1, 2, 3, 112, 112)
    with torch.no_grad():
        assert torch.equal(tiny_vggt(x)["depth"], loaded(x)["depth"])


def test_plain_state_dict_pt_roundtrip(tiny_vggt: VGGT, tmp_path: Path) -> None:
    torch.save(_state(tiny_vggt), tmp_path / "model.pt")
    loaded = load_vggt(tmp_path, VGGTConfig.tiny())
    _assert_same_state(tiny_vggt, loaded)


def test_official_track_head_is_dropped_with_a_log(tiny_vggt: VGGT, tmp_path: Path, caplog) -> None:
    state = _state(tiny_vggt)
    state["track_head.feature_extractor.norm.weight"] = torch.ones(128)
    state["track_head.tracker.query_ref_token"] = torch.zeros(1, 2, 388)
    save_file(state, str(tmp_path / "model.safetensors"))
    with caplog.at_level(logging.INFO, logger="mix3d_core.models.vggt.loader"):
        loaded = load_vggt(tmp_path, VGGTConfig.tiny())
    assert "dropped 2 track_head" in caplog.text
    _assert_same_state(tiny_vggt, loaded)


def test_official_hub_config_json_is_understood(tiny_vggt: VGGT, tmp_path: Path) -> None:
    save_vggt(tiny_vggt, tmp_path)
    data = json.loads((tmp_path / "config.json").read_text())
    data["enable_track"] = True  # as the official PyTorchModelHubMixin config may carry
    (tmp_path / "config.json").write_text(json.dumps(data))
    assert load_vggt(tmp_path).config == VGGTConfig.tiny()
    (tmp_path / "config.json").write_text(json.dumps({"not_a_field": 1}))
    with pytest.raises(ValueError, match="not_a_field"):
        load_vggt(tmp_path)


def test_aggregator_only_load(tiny_vggt: VGGT, tmp_path: Path) -> None:
    save_vggt(tiny_vggt, tmp_path)
    agg_only = load_vggt(tmp_path, with_heads=False)
    assert agg_only.camera_head is None and agg_only.depth_head is None and agg_only.point_head is None
    _assert_same_state(tiny_vggt.aggregator, agg_only.aggregator)


def test_missing_directory_and_file_errors_name_the_path(tmp_path: Path) -> None:
    missing = tmp_path / "no_such_vggt"
    with pytest.raises(FileNotFoundError, match="no_such_vggt"):
        load_vggt(missing)
    empty = tmp_path / "empty_dir"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty_dir.*model\.safetensors"):
        load_vggt(empty)


def test_mismatched_weights_raise_naming_the_file(tiny_vggt: VGGT, tmp_path: Path) -> None:
    state = _state(tiny_vggt)
    del state["aggregator.camera_token"]
    save_file(state, str(tmp_path / "model.safetensors"))
    with pytest.raises(RuntimeError, match=r"(?s)model\.safetensors.*camera_token"):
        load_vggt(tmp_path, VGGTConfig.tiny())


def test_pt_must_be_a_plain_state_dict(tmp_path: Path) -> None:
    torch.save({"model": {"w": torch.zeros(1)}, "epoch": 3}, tmp_path / "model.pt")
    with pytest.raises(ValueError, match="plain state dict"):
        load_vggt(tmp_path, VGGTConfig.tiny())


def test_load_to_dtype(tiny_vggt: VGGT, tmp_path: Path) -> None:
    save_vggt(tiny_vggt, tmp_path)
    half = load_vggt(tmp_path, dtype=torch.bfloat16)
    assert half.aggregator.camera_token.dtype == torch.bfloat16
    assert half.aggregator.patch_embed.proj.weight.dtype == torch.bfloat16
    with torch.no_grad():
        feats = half.aggregator(torch.rand(1, 2, 3, 112, 112), layers=[-1])[0][0]  # float32 input
    assert feats.dtype == torch.bfloat16
