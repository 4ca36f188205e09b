"""One observation processor: a recorded frame reaches the model as the same tensor through the
ROS path (sensor_msgs/Image -> camera_node -> Observation -> policy_io) and the training path
(BagDataset), for cameras smaller than, equal to and larger than the policy's image size."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from mix3d_core import contract
from mix3d_core.data import synthetic
from mix3d_core.data.dataset import BagDataset, DatasetConfig
from mix3d_ros.nodes import policy_io
from mix3d_ros import transport as tr
from mix3d_ros.nodes.camera_node import CameraNode

pytestmark = pytest.mark.ros
POLICY_SIZE = 48
CAMERAS = ("primary", "wrist")


def _policy(size: int):
    cfg = SimpleNamespace(camera_names=CAMERAS, image_size=size, expert=SimpleNamespace(state_dim=8))
    return SimpleNamespace(config=cfg)


def _ros_images(frames: list[np.ndarray], camera_image_size: int, policy) -> torch.Tensor:
    """What policy_node feeds the model for these recorded frames."""
    node = SimpleNamespace(p={"image_size": camera_image_size})  # _prepare reads only its parameter
    views = {}
    for name, rgb in zip(CAMERAS, frames):
        img = tr.image_array(tr.deserialize(tr.serialize(contract.image_msg(rgb, 7), tr.IMAGE), tr.IMAGE))
        views[name] = CameraNode._prepare(node, img)
    obs_msg = tr.observation_msg(views, 7, joint_names=list(synthetic.JOINT_NAMES),
                                 joint_positions=synthetic.state(0))
    wire = tr.deserialize(tr.serialize(obs_msg, tr.OBSERVATION), tr.OBSERVATION)
    images, names, joints = tr.observation_arrays(wire)
    return policy_io.policy_obs(policy, images, names, "pick", joints.astype(np.float32))["images"]


@pytest.mark.parametrize("camera_hw", [(32, 32), (POLICY_SIZE, POLICY_SIZE), (96, 96), (36, 60), (80, 40)])
def test_ros_and_dataset_paths_give_identical_model_inputs(tmp_path, camera_hw):
    bag = synthetic.write_episode(tmp_path, "ep", steps=2, cameras=CAMERAS, hw=camera_hw)
    ds = BagDataset(bag, DatasetConfig(camera_names=CAMERAS, image_size=(POLICY_SIZE, POLICY_SIZE),
                                       chunk_len=2, cache_index=False))
    # the frames as recorded (camera resolution), read back from the bag
    recorded = [ds.frame(0, v, 1, resize=False) for v in range(len(CAMERAS))]
    assert recorded[0].shape[:2] == camera_hw
    train_images = ds[1]["images"][None]  # [1, V, 3, s, s]
    policy = _policy(POLICY_SIZE)
    # camera_node at the policy's size (as the graph launches it) and at its own size (0)
    for camera_image_size in (POLICY_SIZE, 0):
        ros_images = _ros_images(recorded, camera_image_size, policy)
        assert ros_images.shape == (1, len(CAMERAS), 3, POLICY_SIZE, POLICY_SIZE)
        assert ros_images.dtype == train_images.dtype == torch.float32
        assert torch.equal(ros_images, train_images), (camera_hw, camera_image_size)
    ds.close()


def test_upscaling_uses_the_one_rule_not_area_interpolation():
    # the rule: INTER_AREA shrinking, INTER_LINEAR enlarging; the old stage resize (always
    # INTER_AREA) replicated pixels when enlarging and disagreed with training there
    import cv2

    from mix3d_core.processor import resize_rgb

    small = np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    up = resize_rgb(small, 40)
    assert np.array_equal(up, cv2.resize(small, (40, 40), interpolation=cv2.INTER_LINEAR))
    assert not np.array_equal(up, cv2.resize(small, (40, 40), interpolation=cv2.INTER_AREA))
    big = np.random.default_rng(1).integers(0, 256, (64, 64, 3), dtype=np.uint8)
    assert np.array_equal(resize_rgb(big, 40), cv2.resize(big, (40, 40), interpolation=cv2.INTER_AREA))
    # and the ROS stage resizes with it
    got = policy_io.preprocess(np.stack([small, small]), 40)
    want = torch.from_numpy(up).permute(2, 0, 1).float() / 255.0  # [3, 40, 40]
    assert torch.equal(got[0, 0], want) and torch.equal(got[0, 1], want)
