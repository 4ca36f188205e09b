"""Trainer loop behaviour on a tiny deterministic stand-in policy (fast, no real model)."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

from mix3d_core.train import state as train_state
from mix3d_core.train.config import load_config
from mix3d_core.train.trainer import Trainer, autocast_dtype

_spec = importlib.util.spec_from_file_location("ddp_worker", Path(__file__).with_name("ddp_worker.py"))
ddp_worker = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ddp_worker)


def _cfg(tmp_path, **kw):
    base = dict(out=str(tmp_path / "ck"), batch_size=4, num_workers=0, warmup_steps=0, log_every=1,
                val_every=2, save_every=1000, max_steps=6)
    return load_config("tiny", overrides={**base, **kw})


def test_time_budget_stops_and_checkpoints(tmp_path):
    torch.manual_seed(0)
    cfg = _cfg(tmp_path, max_steps=10_000, time_budget_min=1e-6)
    res = Trainer(cfg, ddp_worker.ToyPolicy(), ddp_worker.toy_data(), ddp_worker.toy_data(8), collate_fn=ddp_worker.toy_collate).fit()
    assert res.stopped_by == "time_budget" and 1 <= res.step < 10_000
    info = json.loads((tmp_path / "ck" / train_state.STATE_JSON).read_text())
    assert info["step"] == res.step and (tmp_path / "ck" / "model.safetensors").is_file()
    assert (tmp_path / "ck" / "loss_curve.png").is_file()


def test_validation_is_repeatable_and_falls(tmp_path):
    torch.manual_seed(0)
    tr = Trainer(_cfg(tmp_path, max_steps=30), ddp_worker.ToyPolicy(), ddp_worker.toy_data(), ddp_worker.toy_data(8),
                 collate_fn=ddp_worker.toy_collate)
    assert tr.validate() == tr.validate()  # fixed noise/order: the same model gives the same value
    res = tr.fit()
    vals = [r["val_total"] for r in res.val_history]
    assert res.val_history[0]["step"] == 0 and vals[-1] < vals[0]
    assert [r["step"] for r in res.history] == list(range(1, 31))


def test_non_finite_loss_is_an_error_naming_the_step(tmp_path):
    data = ddp_worker.toy_data()
    data[0]["y"] = torch.full((3,), float("nan"))
    tr = Trainer(_cfg(tmp_path, batch_size=16), ddp_worker.ToyPolicy(), data, None, collate_fn=ddp_worker.toy_collate)
    with pytest.raises(FloatingPointError, match="step 0"):
        tr.fit()


def test_autocast_choice():
    assert autocast_dtype("auto", torch.device("cpu")) is None  # bf16 off on CPU by default
    assert autocast_dtype("bf16", torch.device("cpu")) is torch.bfloat16
    assert autocast_dtype("fp32", torch.device("cuda", 0)) is None
