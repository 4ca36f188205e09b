"""Episodes as rosbag2 (MCAP) bags: writing, reading, training samples, LeRobot export/import.

Never imports rclpy: everything here works without a ROS graph (rosbags + mcap).
"""
from mix3d_core.data.bag_reader import BagError, BagReader, EpisodeInfo, RawMessage, open_bag
from mix3d_core.data.bag_writer import BagWriterConfig, EpisodeBagWriter
from mix3d_core.data.dataset import BagDataset, DatasetConfig, Stats, collate, find_bags

__all__ = ["BagDataset", "BagError", "BagReader", "BagWriterConfig", "DatasetConfig", "EpisodeBagWriter",
           "EpisodeInfo", "RawMessage", "Stats", "collate", "find_bags", "open_bag"]
