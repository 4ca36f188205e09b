"""Episodes as rosbag2 (MCAP) bags: writing, reading, training samples, LeRobot export/import.

Never imports rclpy: everything here works without a ROS graph (rosbags + mcap).
The names below are loaded on first use (PEP 562), so importing a light submodule such as
``mix3d_core.data.bag_writer`` (the recorder, the replay) does not pull in torch via the dataset.
Message names and builders live in the robot-boundary contract, ``mix3d_core.contract``.
"""
from __future__ import annotations

import importlib

_EXPORTS = {
    "BagError": "bag_reader", "BagReader": "bag_reader", "EpisodeInfo": "bag_reader",
    "RawMessage": "bag_reader", "open_bag": "bag_reader",
    "BagWriterConfig": "bag_writer", "EpisodeBagWriter": "bag_writer",
    "BagDataset": "dataset", "DatasetConfig": "dataset", "Stats": "dataset", "collate": "dataset",
    "find_bags": "dataset",
    "FeatureCacheError": "feature_cache", "feature_hash": "feature_cache",
    "build_feature_cache": "feature_cache_build",
    "CachedFeatureDataset": "feature_cache_data", "collate_cached": "feature_cache_data",
    "open_feature_cache": "feature_cache_data",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
