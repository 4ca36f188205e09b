"""Warm start (`mix3d train --init-from DIR`): a fresh run whose policy begins with the weights of
another policy checkpoint instead of a random init.

Unlike `--resume` (the same run continued: its config, optimizer, schedule and step), a warm start
is a new run with its own config, optimizer and LR schedule; only weights carry over. What is
loaded and what is not:
- every trainable tensor of the checkpoint (action expert, fusion, object tokens, ...) that the new
  policy has, with the same shape. A checkpoint tensor the new policy lacks, or has in another
  shape, is an error naming it: the two are different architectures, and silently dropping part of
  the weights is how a warm start turns into a random init without anyone noticing.
- a tensor the new policy has and the checkpoint lacks keeps its fresh init, and the log lists it.
  That is the point of a warm start after adding an input, e.g. PolicyConfig.geo_objects_lift,
  whose encoder starts at zero so the warm-started policy computes what the checkpoint computed.
- the frozen backbones (VGGT, its object head and lift) come from this run's config
  (`policy.vggt_path`), not from the checkpoint: they are what the feature cache is keyed by. A
  checkpoint trained on other backbone weights is loaded with a warning.
- the MLLM comes from the checkpoint's `mllm/` when it is trained here (freeze_mllm false), and
  from `policy.mllm.model_dir` when frozen (the frozen MLLM is part of the recipe, like the VGGT).
Normalisation statistics are refitted on this run's training split, as for any fresh run.
"""
from __future__ import annotations

import logging
from pathlib import Path

import torch

from mix3d_core.policy import checkpoint
from mix3d_core.train.config import ConfigError

logger = logging.getLogger(__name__)

# frozen, loaded from policy.vggt_path when the policy is built
FROZEN_PREFIXES = ("vggt.", "geo_objects.head.", "geo_objects.lift.")


def warm_start(policy, path: str | Path, *, load_mllm: bool) -> dict[str, list[str]]:
    """Load checkpoint `path`'s weights into the freshly built `policy` in place (module doc).
    Returns {"loaded", "fresh", "frozen_differs"} key lists."""
    root = Path(path)
    try:
        checkpoint.load_config(root)  # a directory that is not a policy checkpoint fails here, named
        state = checkpoint.read_weights(root)
    except (FileNotFoundError, ValueError) as exc:
        raise ConfigError(f"init_from: {exc}") from exc
    own = policy.state_dict()
    unknown = sorted(k for k in state if k not in own and not k.startswith(FROZEN_PREFIXES))
    shape = sorted(f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}" for k in state
                   if k in own and state[k].shape != own[k].shape)
    if unknown or shape:
        raise ConfigError(f"init_from {root}: its weights do not fit this policy config: tensors this policy "
                          f"lacks {unknown[:6]}{' ...' if len(unknown) > 6 else ''}, other shapes {shape[:6]}")
    frozen = {k for k in state if k.startswith(FROZEN_PREFIXES)}
    differs = sorted(k for k in frozen if k in own and not torch.equal(state[k].to(own[k].dtype), own[k]))
    if differs:
        logger.warning("init_from %s was trained with other frozen backbone weights (%d tensors differ, e.g. %s); "
                       "this run uses its config's (policy.vggt_path)", root, len(differs), differs[0])
    load = {k: v for k, v in state.items() if k not in frozen}
    policy.load_state_dict(load, strict=False)
    fresh = sorted(k for k in own if k not in state and not k.startswith(("mllm.",) + FROZEN_PREFIXES))
    if load_mllm:
        _load_mllm(policy, root)
    logger.info("warm start from %s: %d tensors loaded%s; %d keep their fresh init%s", root, len(load),
                " (+ its MLLM)" if load_mllm else "", len(fresh), f": {fresh[:8]}" if fresh else "")
    return {"loaded": sorted(load), "fresh": fresh, "frozen_differs": differs}


def _load_mllm(policy, root: Path) -> None:
    from mix3d_core.models.mllm import MLLMEncoder

    src = MLLMEncoder.from_pretrained(root / checkpoint.MLLM_DIR)
    try:
        policy.mllm.model.load_state_dict(src.model.state_dict(), strict=True)
    except RuntimeError as exc:
        raise ConfigError(f"init_from {root}: its MLLM does not fit this policy's ({exc})") from exc


__all__ = ["FROZEN_PREFIXES", "warm_start"]
