"""From a TrainConfig to a trained checkpoint: policy, bag datasets, normalisation, resume, DDP."""
from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from mix3d_core.train import distributed
from mix3d_core.train import state as train_state
from mix3d_core.train.config import ConfigError, TrainConfig
from mix3d_core.train.trainer import Trainer, TrainResult

logger = logging.getLogger(__name__)


def _check_vggt_path(cfg: TrainConfig) -> None:
    vggt_path = cfg.policy.vggt_path
    if vggt_path and not Path(vggt_path).exists():
        raise FileNotFoundError(f"policy.vggt_path (vggt_checkpoint) {vggt_path} does not exist")


def build_policy(cfg: TrainConfig):
    """The untrained policy of `cfg.policy` (a VGGT path that does not exist is an error here,
    before any backbone is built)."""
    from mix3d_core.policy import VLAPolicy

    _check_vggt_path(cfg)
    return VLAPolicy(cfg.policy)


def for_data(cfg: TrainConfig, train_ds, val_ds) -> TrainConfig:
    """`cfg` with its policy for the robot of the data (`BagDataset.embodiment`): training on bags
    of embodiment X builds a policy for X; bags of two robots are refused in one line."""
    from mix3d_core.data.dataset import episodes_embodiment

    emb = episodes_embodiment(train_ds.episodes + val_ds.episodes, cfg.policy.camera_names)
    if emb == cfg.policy.embodiment:
        return cfg
    logger.info("data embodiment %s: the policy is built for it", emb.describe())
    return dataclasses.replace(cfg, policy=cfg.policy.for_embodiment(emb))


def check_policy_fits_data(policy_cfg, data_cfg: TrainConfig, what: str) -> None:
    """A checkpoint's policy (resumed, or the warm start's) must be for the data's robot."""
    from mix3d_core.contract import check_compatible

    check_compatible(policy_cfg.embodiment, data_cfg.policy.embodiment, what, cameras=policy_cfg.camera_names)


def build_datasets(cfg: TrainConfig, policy_cfg):
    """(train, val) bag datasets shaped for the policy, split by whole episodes."""
    from mix3d_core.data import BagDataset, DatasetConfig

    if not cfg.data:
        raise ConfigError("train config: data (a directory of episode bags) is required")
    missing = [d for d in cfg.data if not Path(d).exists()]
    if missing:
        raise FileNotFoundError(f"training data {', '.join(missing)} does not exist")
    dcfg = DatasetConfig(camera_names=tuple(policy_cfg.camera_names),
                         image_size=(policy_cfg.image_size, policy_cfg.image_size),
                         chunk_len=policy_cfg.expert.horizon)
    ds = BagDataset(cfg.data, dcfg)
    for bag, why in ds.skipped:
        logger.warning("skipped bag %s: %s", bag, why)
    if not ds.episodes:
        # ConfigError: `mix3d train` reports it as one line (exit status 2), not a traceback
        why = f"; {len(ds.skipped)} skipped, e.g. {ds.skipped[0][0]}: {ds.skipped[0][1]}" if ds.skipped else \
            " (no bag directories or .mcap files found)"
        raise ConfigError(f"no readable episode bags in {', '.join(map(str, cfg.data))}{why}")
    train, val = ds.split(cfg.val_fraction, seed=cfg.seed)
    logger.info("data: %d episodes (%d samples) for training, %d episodes (%d samples) held out",
                len(train.episodes), len(train), len(val.episodes), len(val))
    return train, val


def data_provenance(data_dirs: str | Sequence[str]) -> dict[str, Any]:
    """Tasks and seeds of every episode bag under `data_dirs` (from metadata.yaml custom_data), so
    `mix3d eval` can check that its seeds are held out. Bags are found exactly as the dataset finds
    them (`find_bags`), so a folder of symlinked bags is covered (`Path.rglob` skips symlinks)."""
    import yaml

    from mix3d_core.data.bag_reader import load_metadata
    from mix3d_core.data.dataset import find_bags

    episodes = []
    data_dirs = [data_dirs] if isinstance(data_dirs, (str, Path)) else list(data_dirs)
    for bag in find_bags(data_dirs):
        meta = bag / "metadata.yaml"
        try:
            info = load_metadata(meta)["rosbag2_bagfile_information"]
            cd = info.get("custom_data") or {}
            episodes.append({"bag": meta.parent.name, "task": cd.get("mix3d.task", ""),
                             "seed": int(cd["mix3d.seed"])})
        except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
            continue  # a bag without episode metadata has no seed to protect
    return {"data": [str(d) for d in data_dirs], "episodes": episodes,
            "data_seeds": sorted({e["seed"] for e in episodes})}


def fit_normalizers(policy, train_ds) -> None:
    """Stats from the training split only (per control step, so every step counts once)."""
    actions = torch.from_numpy(np.concatenate([e.actions for e in train_ds.episodes])).float()  # [N, d_a]
    states = torch.from_numpy(np.concatenate([e.state for e in train_ds.episodes])).float()     # [N, d_s]
    policy.fit_normalizers(actions[:, None], states)


def _resume_view(saved: dict[str, Any]) -> dict[str, Any]:
    """The saved trainer config (trainer_state.json) with `fusion` at the top, as configs saved
    before the typed policy had it (migration: newer ones keep it in policy.fusion)."""
    policy = saved.get("policy")
    if isinstance(policy, dict) and "fusion" in policy:
        return {**saved, "fusion": policy["fusion"]}
    return saved


def _check_resume_compatible(cfg: TrainConfig, info: dict[str, Any], ckpt: Path) -> None:
    old = _resume_view(info.get("config", {}))
    for key in ("preset", "fusion", "batch_size", "lr_mllm", "lr_expert", "warmup_steps"):
        if key in old and old[key] != getattr(cfg, key):
            logger.warning("resuming %s with %s=%r (checkpoint was trained with %r)",
                           ckpt, key, getattr(cfg, key), old[key])
    for key in ("preset", "fusion", "freeze_mllm"):  # freezing changes the optimizer's groups
        if key in old and old[key] != getattr(cfg, key):
            raise ConfigError(f"cannot resume {ckpt}: it was trained with {key}={old[key]!r}, "
                              f"not {getattr(cfg, key)!r}")


def run_training(cfg: TrainConfig, *, resume: bool = False) -> TrainResult:
    if not cfg.out:
        raise ConfigError("train config: out (the checkpoint directory) is required")
    out = Path(cfg.out)
    info = distributed.setup(cfg.distributed)
    try:
        resume_state = None
        if train_state.has_state(out):
            if not resume:
                raise FileExistsError(f"{out} already holds a training checkpoint; pass --resume to "
                                      "continue it or choose another --out")
            meta = train_state.load_state(out, optimizer=None, scheduler=None, restore_rng=False)
            _check_resume_compatible(cfg, meta, out)
            resume_state = {"dir": str(out)}
        elif resume:
            logger.warning("--resume given but %s holds no trainer state: starting fresh", out)
        _check_vggt_path(cfg)
        torch.manual_seed(cfg.seed)  # identical initial weights on every rank
        if resume_state is not None:
            from mix3d_core.policy import VLAPolicy

            policy = VLAPolicy.from_pretrained(str(out))
            train_ds, val_ds = build_datasets(cfg, policy.config)
            check_policy_fits_data(policy.config, for_data(cfg, train_ds, val_ds),
                                   f"cannot resume {out} on {', '.join(map(str, cfg.data))}")
        else:
            train_ds, val_ds = build_datasets(cfg, cfg.policy)  # the policy's views, size and horizon
            cfg = for_data(cfg, train_ds, val_ds)
            if cfg.init_from:
                from mix3d_core.policy.checkpoint import load_config

                try:
                    init_cfg = load_config(cfg.init_from)
                except (FileNotFoundError, ValueError) as exc:
                    raise ConfigError(f"init_from: {exc}") from exc
                check_policy_fits_data(init_cfg, cfg, f"--init-from {cfg.init_from} on {', '.join(map(str, cfg.data))}")
            policy = build_policy(cfg)
            if cfg.init_from:
                from mix3d_core.train.warm_start import warm_start

                warm_start(policy, cfg.init_from, load_mllm=not cfg.freeze_mllm)
        if resume_state is not None and cfg.init_from:
            logger.info("resuming %s: init_from %s is not read (the checkpoint already holds the run's weights)",
                        out, cfg.init_from)
        if resume_state is None:
            fit_normalizers(policy, train_ds)
        from mix3d_core.data import collate

        collate_fn = collate
        if cfg.feature_cache:
            from mix3d_core.data.feature_cache_data import collate_cached, open_feature_cache

            train_ds, val_ds = open_feature_cache(
                policy, train_ds, val_ds, freeze_mllm=cfg.freeze_mllm, rebuild=cfg.rebuild_feature_cache,
                rank=info.rank, world_size=info.world_size, device=info.device)
            collate_fn = collate_cached
        trainer = Trainer(cfg, policy, train_ds, val_ds, collate_fn=collate_fn, dist_info=info,
                          resume_state=resume_state, provenance=data_provenance(cfg.data))
        result = trainer.fit()
        if info.is_main:
            logger.info("trained to step %d (%s): %.1f samples/s, data wait %.1f%% -> %s",
                        result.step, result.stopped_by, result.samples_per_s,
                        100 * result.data_wait_fraction, result.checkpoint)
        return result
    finally:
        distributed.teardown(info)
