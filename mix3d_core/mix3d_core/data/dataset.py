"""Bag directories -> training samples for the policy (batch contract in docs/interfaces.md).

Sample at control step t of an episode (alignment rule: see ``episode_index``):
``images`` [V, 3, H, W] float32 in [0, 1] (views in ``camera_names`` order, resized),
``state`` [d_s], ``actions`` [T, d_a] = a[t : t+T], ``action_mask`` [T] (False past the episode
end, where the padding repeats the last action, and past the window's first altered step of a
recovery demo), ``instruction`` str.

Reading is lazy: per bag only the index (stamps, state, actions, image locations) is held in
memory; each view is read from its MCAP chunk and decoded on access.  A bag that fails to index
is logged and listed in ``skipped``; the others load.  Splits are by episode, never by frame.
"""
from __future__ import annotations

import logging
import os
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mix3d_core.processor.image import resize_rgb, views_to_tensor

from mix3d_core import contract
from mix3d_core.data.bag_reader import BagError
from mix3d_core.data.episode_index import EpisodeIndex, build_index
from mix3d_core.data.mcap_scan import McapFileError, read_chunk
from mix3d_core.contract import Embodiment, check_compatible, mix3d_typestore

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DatasetConfig:
    camera_names: tuple[str, ...] = contract.DEFAULT_CAMERAS
    image_size: tuple[int, int] = (224, 224)     # (H, W) the policy takes
    chunk_len: int = 16                          # T
    tolerance_ns: int = 100_000_000              # half a 5 Hz control period
    cache_index: bool = True

    def __post_init__(self) -> None:
        if not self.camera_names:
            raise ValueError("camera_names must name at least one camera")
        if len(self.image_size) != 2 or min(self.image_size) < 1:
            raise ValueError(f"image_size must be (H, W) > 0, got {self.image_size}")
        if self.chunk_len < 1:
            raise ValueError(f"chunk_len must be >= 1, got {self.chunk_len}")
        if self.tolerance_ns < 0:
            raise ValueError(f"tolerance_ns must be >= 0, got {self.tolerance_ns}")

    @classmethod
    def tiny(cls) -> "DatasetConfig":
        return cls(image_size=(64, 64), chunk_len=4)

    @classmethod
    def full(cls) -> "DatasetConfig":
        return cls()


@dataclass(frozen=True)
class Stats:
    mean: np.ndarray
    std: np.ndarray
    min: np.ndarray
    max: np.ndarray

    @classmethod
    def of(cls, x: np.ndarray) -> "Stats":
        x = x.astype(np.float64)
        return cls(x.mean(0), x.std(0), x.min(0), x.max(0))

    def to_dict(self) -> dict[str, list[float]]:
        return {k: getattr(self, k).tolist() for k in ("mean", "std", "min", "max")}


def is_bag(path: Path) -> bool:
    return path.is_dir() and ((path / "metadata.yaml").is_file() or any(path.glob("*.mcap")))


def find_bags(paths: str | Path | Sequence[str | Path]) -> list[Path]:
    """Bag directories named by ``paths``: bags themselves, or folders whose children are bags."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    out: list[Path] = []
    for p in map(Path, paths):
        if is_bag(p) or p.suffix == ".mcap" or not p.is_dir():
            out.append(p)  # a missing path is reported by the indexer, not dropped here
        else:
            out.extend(sorted(c for c in p.iterdir() if is_bag(c)))
    return out


def dataset_cameras(paths: str | Path | Sequence[str | Path]) -> tuple[str, ...]:
    """The cameras every bag under `paths` records (`primary` first, then sorted), for training on
    a dataset with other camera names without listing them (`mix3d train --cameras-from-data`).
    Unreadable bags are skipped here; the indexer reports them."""
    from mix3d_core.data.bag_reader import open_bag

    common: set[str] | None = None
    for bag in find_bags(paths):
        try:
            with open_bag(bag) as r:
                cams = set(contract.cameras_of_topics(r.topics))
        except BagError:
            continue
        common = cams if common is None else common & cams
    if not common:
        raise BagError(f"no camera that every bag records under {', '.join(map(str, [paths] if isinstance(paths, (str, Path)) else paths))}")
    return tuple(contract.cameras_of_topics(contract.image_topic(c) for c in common))


def episodes_embodiment(episodes: Sequence[EpisodeIndex], cameras: Sequence[str] | None = None) -> Embodiment:
    """The one embodiment of indexed episodes (the first's): every other must be compatible with
    it for the views `cameras`, else `EmbodimentMismatch` in one line naming both and the bags."""
    if not episodes:
        raise ValueError("no episodes: no embodiment")
    first = episodes[0]
    for ep in episodes[1:]:
        if ep.embodiment is not first.embodiment and ep.embodiment != first.embodiment:
            check_compatible(first.embodiment, ep.embodiment, f"bags {first.bag} and {ep.bag} mix two robots",
                             cameras=cameras)
    return first.embodiment


class BagDataset(torch.utils.data.Dataset):
    # False when the frozen features the images would feed are cached (data.feature_cache_data):
    # samples then carry no "images" and nothing is decoded
    load_images: bool = True

    def __init__(self, bags: str | Path | Sequence[str | Path], cfg: DatasetConfig | None = None,
                 *, _episodes: list[EpisodeIndex] | None = None) -> None:
        self.cfg = cfg or DatasetConfig()
        self.skipped: list[tuple[Path, str]] = []
        if _episodes is None:
            _episodes = []
            for bag in tqdm(find_bags(bags), desc="indexing bags", unit="bag", leave=False):
                try:
                    _episodes.append(build_index(bag, self.cfg.camera_names, self.cfg.tolerance_ns,
                                                 cache=self.cfg.cache_index))
                except (BagError, McapFileError, OSError, ValueError) as exc:
                    logger.error("skipping bag %s: %s", bag, exc)
                    self.skipped.append((Path(bag), str(exc)))
        self.episodes = _episodes
        self._starts = np.cumsum([0] + [len(e) for e in self.episodes])  # [E+1]
        self._files: dict[Path, object] = {}
        self._pid = os.getpid()
        self._chunks: OrderedDict[tuple[Path, int], list] = OrderedDict()
        self._ts = mix3d_typestore()

    def __len__(self) -> int:
        return int(self._starts[-1])

    def locate(self, i: int) -> tuple[int, int]:
        if not 0 <= i < len(self):
            raise IndexError(f"sample {i} out of range [0, {len(self)})")
        e = int(np.searchsorted(self._starts, i, side="right")) - 1
        return e, i - int(self._starts[e])

    def action_window(self, e: int, t: int) -> tuple[np.ndarray, np.ndarray]:
        """a[t : t+T] [T, d_a] and its mask [T] (padding repeats the last action). The mask also
        ends after the first altered step of the window (`episode_index`): the labels past it
        answer a state the expert's own actions did not lead to, so they are not its plan from t."""
        ep = self.episodes[e]
        acts = ep.actions
        T, n = self.cfg.chunk_len, len(acts)
        idx = np.minimum(np.arange(t, t + T), n - 1)
        mask = np.arange(t, t + T) < n
        hit = np.flatnonzero(ep.altered[t:t + T])
        if hit.size:
            mask[hit[0] + 1:] = False
        return acts[idx], mask

    def frame(self, e: int, v: int, t: int, resize: bool = True) -> np.ndarray:
        """uint8 [H, W, 3] RGB of view v at step t of episode e (resized to ``image_size``)."""
        ep = self.episodes[e]
        file = ep.files[int(ep.img_file[v, t])]
        key = (file, int(ep.img_offset[v, t]))
        msgs = self._chunks.get(key)
        if msgs is None:
            if os.getpid() != self._pid:  # a DataLoader worker must not share file offsets
                self._files, self._chunks, self._pid = {}, OrderedDict(), os.getpid()
            f = self._files.get(file) or self._files.setdefault(file, file.open("rb"))
            msgs = read_chunk(f, key[1])
            self._chunks[key] = msgs
            if len(self._chunks) > 8:
                self._chunks.popitem(last=False)
        ch, lt = int(ep.img_channel[v, t]), int(ep.img_time[v, t])
        for m in msgs:
            if m.channel_id == ch and m.log_time == lt:
                rgb = contract.image_to_rgb(self._ts.deserialize_cdr(m.data, contract.IMAGE))
                break
        else:
            raise BagError(f"{file}: image message (channel {ch}, t={lt}) missing from its chunk")
        H, W = self.cfg.image_size
        if resize:
            # the same resize as evaluation and the nodes (mix3d_core.processor), so training images
            # match what the policy sees in closed loop
            rgb = resize_rgb(rgb, (H, W))
        return rgb

    def __getitem__(self, i: int) -> dict:
        e, t = self.locate(i)
        ep = self.episodes[e]
        actions, mask = self.action_window(e, t)
        sample = {
            "state": torch.from_numpy(ep.state[t].copy()),                            # [d_s]
            "actions": torch.from_numpy(actions.copy()),                              # [T, d_a]
            "action_mask": torch.from_numpy(mask),                                    # [T]
            "instruction": ep.instruction,
            "episode_index": e,
            "frame_index": t,
        }
        if self.load_images:
            views = [self.frame(e, v, t, resize=False) for v in range(len(self.cfg.camera_names))]
            sample["images"] = views_to_tensor(views, self.cfg.image_size)  # [V, 3, H, W]
        return sample

    # -- corpus-level ---------------------------------------------------------------------------
    @property
    def embodiment(self) -> Embodiment:
        """The robot of every episode (`episodes_embodiment`: two robots are refused in one line)."""
        return episodes_embodiment(self.episodes, self.cfg.camera_names)

    def stats(self) -> dict[str, Stats]:
        """Normalisation statistics of state and action over every step of every episode."""
        if not self.episodes:
            raise ValueError("empty dataset: no statistics")
        return {"state": Stats.of(np.concatenate([e.state for e in self.episodes])),
                "action": Stats.of(np.concatenate([e.actions for e in self.episodes]))}

    def subset(self, episode_indices: Sequence[int]) -> "BagDataset":
        return BagDataset([], self.cfg, _episodes=[self.episodes[i] for i in episode_indices])

    def split(self, val_fraction: float = 0.1, seed: int = 0) -> tuple["BagDataset", "BagDataset"]:
        """(train, val) by whole episodes; val gets round(fraction * E) episodes (>= 1 if E >= 2)."""
        train, val = split_indices(len(self.episodes), val_fraction, seed)
        return self.subset(train), self.subset(val)

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()


def split_indices(n: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """(train, val) sorted indices of n episodes: val gets round(fraction * n) of them (>= 1 and
    <= n - 1 when the fraction is > 0 and n >= 2), drawn by a seeded permutation. The one split rule
    (`BagDataset.split`, and benchmarks that split bag paths without reading them)."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    n_val = int(round(val_fraction * n))
    if val_fraction > 0 and n >= 2:
        n_val = max(1, min(n_val, n - 1))
    perm = np.random.default_rng(seed).permutation(n)
    return sorted(int(i) for i in perm[n_val:]), sorted(int(i) for i in perm[:n_val])


def collate(samples: Sequence[dict]) -> dict:
    """List of samples -> the policy batch (docs/interfaces.md)."""
    if not samples:
        raise ValueError("collate got an empty list")
    batch = {
        "instruction": [s["instruction"] for s in samples],
        "state": torch.stack([s["state"] for s in samples]),              # [B, d_s]
        "actions": torch.stack([s["actions"] for s in samples]),          # [B, T, d_a]
        "action_mask": torch.stack([s["action_mask"] for s in samples]),  # [B, T]
    }
    if "images" in samples[0]:  # absent when the frozen features are cached (load_images False)
        batch["images"] = torch.stack([s["images"] for s in samples])    # [B, V, 3, H, W]
    return batch
