"""Building the frozen-feature cache (layout and hashes: ``feature_cache``).

Work splits over processes by bag (``shard=(i, n)`` takes bags i, i+n, ...), so n builders on n
cores (or ranks) fill one cache without coordination: every shard is written atomically and the
manifests they write are identical.
"""
from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from mix3d_core.data import feature_cache

logger = logging.getLogger(__name__)


def dataset_config(policy):
    """The DatasetConfig training uses for `policy` (`train.run.build_datasets`)."""
    from mix3d_core.data.dataset import DatasetConfig

    c = policy.config
    return DatasetConfig(camera_names=tuple(c.camera_names), image_size=(c.image_size, c.image_size),
                         chunk_len=c.expert.horizon)


def parse_shard(text: str) -> tuple[int, int]:
    """``"i/n"`` -> (i, n) with 0 <= i < n."""
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise feature_cache.FeatureCacheError(f"--shard {text!r}: expected i/n, e.g. 0/2") from None
    if not 0 <= i < n:
        raise feature_cache.FeatureCacheError(f"--shard {text!r}: need 0 <= i < n")
    return i, n


def _images(ds, e: int, lo: int, hi: int) -> torch.Tensor:
    """Views of steps lo..hi-1 exactly as ``BagDataset.__getitem__`` gives them."""
    V = len(ds.cfg.camera_names)
    views = np.stack([np.stack([ds.frame(e, v, t) for v in range(V)]) for t in range(lo, hi)])
    return torch.from_numpy(views).permute(0, 1, 4, 2, 3).float().div_(255.0)  # [b, V, 3, H, W]


def _half(name: str, x: torch.Tensor, bag: str) -> torch.Tensor:
    x = x.float()
    if not torch.isfinite(x).all() or float(x.abs().max()) > feature_cache._FP16_MAX:
        raise feature_cache.FeatureCacheError(f"{bag}: cached {name} is not finite or exceeds the fp16 range "
                                   f"(max |x| = {float(x.abs().max()):.3g})")
    return x.half()


def _pad(xs: list[torch.Tensor], length: int, dim: int) -> torch.Tensor:
    out = []
    for x in xs:
        pad = list(x.shape)
        pad[dim] = length - x.shape[dim]
        out.append(torch.cat([x, x.new_zeros(pad)], dim=dim) if pad[dim] else x)
    return torch.cat(out)


@torch.no_grad()
def compute_bag(policy, ds, e: int, kinds: Sequence[str], batch_size: int,
                device: torch.device) -> dict[str, tuple[dict[str, torch.Tensor], dict[str, str]]]:
    """kind -> (tensors, extra shard metadata) for every step of episode e (policy in eval)."""
    ep = ds.episodes[e]
    geo, layers, masks, info = [], [], {m: [] for m in feature_cache.MLLM_MASKS}, {}
    for lo in range(0, len(ep), batch_size):
        hi = min(lo + batch_size, len(ep))
        imgs = _images(ds, e, lo, hi).to(device)
        if "vggt" in kinds:
            geo.append(policy.vggt(imgs).float().cpu())  # [b, V*P, 2C], raw as geometry() returns
        if "mllm" in kinds:
            out = policy.mllm.encode(imgs, [ep.instruction] * (hi - lo), num_layers=policy.config.cond_layers)
            layers.append(torch.stack(out.layers, dim=1).float().cpu())  # [b, N, L, D]
            for name, m in zip(feature_cache.MLLM_MASKS, (out.mask, out.visual_mask, out.inserted_mask)):
                masks[name].append(m.bool().cpu())  # [b, L]
            info = {"num_views": str(out.num_views), "visual_grid": json_grid(out.visual_grid),
                    "num_layers": str(len(out.layers))}
    result = {}
    if "vggt" in kinds:
        result["vggt"] = ({"geo": _half("geo", torch.cat(geo), ep.bag.name)}, {})
    if "mllm" in kinds:
        L = max(x.shape[2] for x in layers)  # instructions are per bag, so L rarely varies
        t = {"mllm_layers": _half("mllm_layers", _pad(layers, L, 2), ep.bag.name)}
        t.update({name: _pad(ms, L, 1) for name, ms in masks.items()})
        result["mllm"] = (t, info)
    return result


def json_grid(grid) -> str:
    return f"{int(grid[0])}x{int(grid[1])}"


def build_feature_cache(policy, data_dirs: str | Path | Sequence[str | Path] = (),
                        kinds: Sequence[str] | None = None, *, batch_size: int = 16,
                        rebuild: bool = False, shard: tuple[int, int] = (0, 1),
                        device: str | torch.device | None = None, refuse_stale: bool = False,
                        prune: bool = False, dataset=None, progress: bool = True) -> dict[str, Any]:
    """Cache the frozen features of every bag under `data_dirs` (or of an indexed `dataset`).

    kinds: ("vggt", "mllm") or a subset; None = every kind the policy's fusion allows. Complete
    shards of the current hash are skipped unless `rebuild`. `refuse_stale` (training): a cache
    of another hash and none of this one raises FeatureCacheError unless `rebuild`.
    -> a report: kinds, hashes, cache dirs, bags (readable bags of this shard) split into `built`
    and `up_to_date` (complete shards of the current hash, left as they are), `unreadable` (bags
    the indexer could not read, logged and not cached), frames built and seconds per frame.
    """
    from mix3d_core.data.dataset import BagDataset, find_bags

    kinds = feature_cache.check_kinds(policy, tuple(kinds) if kinds is not None else feature_cache.applicable_kinds(policy))
    i, n = shard
    unreadable = 0
    if dataset is None:
        ds = BagDataset(find_bags(data_dirs)[i::n], dataset_config(policy))
        for bag, why in ds.skipped:
            logger.warning("feature cache: skipped bag %s: %s", bag, why)
        unreadable = len(ds.skipped)
        mine = list(range(len(ds.episodes)))
    else:
        ds = dataset
        mine = list(range(i, len(ds.episodes), n))
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    hashes = {k: feature_cache.feature_hash(policy, k) for k in kinds}
    dirs: dict[tuple[str, Path], Path] = {}

    def shard_path(kind: str, ep) -> Path:
        root = feature_cache.cache_root(ep.bag)
        if (kind, root) not in dirs:
            digest, desc = hashes[kind]
            dirs[kind, root] = feature_cache.resolve_cache(root, kind, digest, desc, refuse_stale=refuse_stale,
                                                rebuild=rebuild)
            if prune:
                feature_cache.prune_stale(root, kind, digest)
        return dirs[kind, root] / f"{ep.bag.name}.safetensors"

    todo = []
    for e in mine:
        ep = ds.episodes[e]
        need = [k for k in kinds if rebuild or not feature_cache.shard_ok(shard_path(k, ep), hashes[k][0], ep)]
        if need:
            todo.append((e, need))
    was_training = policy.training
    policy.to(device).eval()
    frames, t0 = 0, time.perf_counter()
    try:
        for e, need in tqdm(todo, desc=f"caching {'+'.join(kinds)} features", unit="bag",
                            disable=not progress or not todo, dynamic_ncols=True):
            ep = ds.episodes[e]
            for kind, (tensors, extra) in compute_bag(policy, ds, e, need, batch_size, device).items():
                meta = {"hash": hashes[kind][0], "kind": kind, "bag": ep.bag.name, "frames": str(len(ep)),
                        "frames_key": feature_cache.frames_key(ep), "format_version": str(feature_cache.FORMAT_VERSION), **extra}
                feature_cache.write_shard(shard_path(kind, ep), tensors, meta)
            frames += len(ep)
    finally:
        policy.train(was_training)
    seconds = time.perf_counter() - t0
    report = {"kinds": list(kinds), "hashes": {k: v[0] for k, v in hashes.items()},
              "dirs": sorted({str(d) for d in dirs.values()}), "shard": f"{i}/{n}",
              "bags": len(mine), "built": len(todo), "up_to_date": len(mine) - len(todo),
              "unreadable": unreadable,
              "frames_built": frames, "seconds": round(seconds, 2),
              "s_per_frame": round(seconds / frames, 4) if frames else None}
    logger.info("feature cache %s", report)
    return report


__all__ = ["build_feature_cache", "compute_bag", "dataset_config", "parse_shard"]
