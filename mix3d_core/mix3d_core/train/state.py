"""Trainer state on disk without pickle: tensors in safetensors, everything else in JSON.

``trainer_state.safetensors`` holds the optimizer moments (``optim.<param index>.<name>``) and
the RNG states; ``trainer_state.json`` holds the step, the scheduler's ``last_epoch``, the
optimizer's param-group hyper-parameters, the loss history and the config it was trained with.
"""
from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

logger = logging.getLogger(__name__)

STATE_TENSORS = "trainer_state.safetensors"
STATE_JSON = "trainer_state.json"


def has_state(ckpt_dir: str | Path) -> bool:
    d = Path(ckpt_dir)
    return (d / STATE_TENSORS).is_file() and (d / STATE_JSON).is_file()


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def save_state(ckpt_dir: str | Path, *, optimizer: torch.optim.Optimizer | None,
               scheduler: Any | None, meta: dict[str, Any]) -> None:
    d = Path(ckpt_dir)
    d.mkdir(parents=True, exist_ok=True)
    tensors: dict[str, torch.Tensor] = {"rng.torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        tensors["rng.cuda"] = torch.cuda.get_rng_state()
    info: dict[str, Any] = dict(meta)
    if optimizer is not None:
        sd = optimizer.state_dict()
        for idx, st in sd["state"].items():
            for name, value in st.items():
                t = value if torch.is_tensor(value) else torch.tensor(value)
                tensors[f"optim.{idx}.{name}"] = t.detach().to("cpu").contiguous()
        groups = []
        for g in sd["param_groups"]:
            groups.append({k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()})
        info["optimizer_param_groups"] = groups
    if scheduler is not None:
        info["scheduler"] = {k: v for k, v in scheduler.state_dict().items() if k != "lr_lambdas"}
    tmp = d / (STATE_TENSORS + ".tmp")
    save_file(tensors, str(tmp))
    os.replace(tmp, d / STATE_TENSORS)
    _atomic_write_text(d / STATE_JSON, json.dumps(info, indent=1))


def load_state(ckpt_dir: str | Path, *, optimizer: torch.optim.Optimizer | None,
               scheduler: Any | None, restore_rng: bool = True) -> dict[str, Any]:
    """Restore optimizer/scheduler/RNG in place; returns the JSON metadata (step, history, ...)."""
    d = Path(ckpt_dir)
    if not has_state(d):
        raise FileNotFoundError(f"no trainer state in {d} (expected {STATE_TENSORS} and {STATE_JSON})")
    info = json.loads((d / STATE_JSON).read_text())
    tensors = load_file(str(d / STATE_TENSORS))
    if optimizer is not None and "optimizer_param_groups" in info:
        saved_groups = info["optimizer_param_groups"]
        live = optimizer.state_dict()
        if [len(g["params"]) for g in saved_groups] != [len(g["params"]) for g in live["param_groups"]]:
            raise ValueError(f"optimizer state in {d} does not match this model's parameter groups "
                             "(was the checkpoint trained with another preset or fusion?)")
        state: dict[int, dict[str, torch.Tensor]] = {}
        for key, t in tensors.items():
            if key.startswith("optim."):
                _, idx, name = key.split(".", 2)
                state.setdefault(int(idx), {})[name] = t
        groups = [{**g, "betas": tuple(g["betas"])} if "betas" in g else g for g in saved_groups]
        optimizer.load_state_dict({"state": state, "param_groups": groups})
    if scheduler is not None and "scheduler" in info:
        sd = scheduler.state_dict()
        sd.update(info["scheduler"])
        scheduler.load_state_dict(sd)
    if restore_rng:
        torch.set_rng_state(tensors["rng.torch"])
        if "rng.cuda" in tensors and torch.cuda.is_available():
            torch.cuda.set_rng_state(tensors["rng.cuda"])
    return info
