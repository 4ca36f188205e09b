"""The episode MP4 of `mix3d demo` / `mix3d replay --video`: decodes (PyAV) with one frame per
primary image, both cameras side by side, the outcome drawn in its colour, at the bag's rate."""
from __future__ import annotations

import numpy as np
import pytest

from mix3d_core.data import synthetic
from mix3d_core.data.bag_reader import BagError
from mix3d_core import contract
from mix3d_core.data.episode_video import episode_frames, render_episode_video
from mix3d_core.data.video import probe_video, read_video

HW = (33, 41)   # odd sides: the canvas must still be yuv420p-encodable


def test_mp4_has_one_frame_per_primary_image(tmp_path):
    bag = synthetic.write_episode(tmp_path / "bags", "ep", steps=7, hw=HW, success=True)
    path, n = render_episode_video(bag, tmp_path / "ep.mp4")
    frames = [rgb for _, rgb in read_video(path)]
    assert n == len(frames) == 7
    info = probe_video(path)
    assert info["video.width"] >= 2 * HW[1] and info["video.height"] > HW[0]
    assert info["video.fps"] == 5                       # the synthetic bag's 0.2 s control period


def test_views_side_by_side_and_outcome_colour(tmp_path):
    ok = synthetic.write_episode(tmp_path / "bags", "ok", steps=2, hw=HW, success=True)
    bad = synthetic.write_episode(tmp_path / "bags", "bad", steps=2, hw=HW, success=False)
    info, frames, fps = episode_frames(ok)
    assert info.instruction == "pick up the red cube" and fps == pytest.approx(5.0)
    band = (frames[1].shape[0] - HW[0]) // 2          # the views sit between two text bands
    np.testing.assert_array_equal(frames[1][band: band + HW[0], : HW[1]], synthetic.frame(1, 0, HW))
    np.testing.assert_array_equal(frames[1][band: band + HW[0], HW[1]: 2 * HW[1]], synthetic.frame(1, 1, HW))

    def footer_colour(frames):
        foot = frames[-1][-(band - 2):].reshape(-1, 3).astype(int)
        lit = foot[foot.sum(1) > 150]
        return lit.mean(0)

    g, r = footer_colour(frames), footer_colour(episode_frames(bad)[1])
    assert g[1] > g[0] and r[0] > r[1]                # SUCCESS green, failure red


def test_bag_without_cameras_is_a_clear_error(tmp_path):
    bag = synthetic.write_episode(tmp_path / "bags", "none", steps=2, hw=HW, cameras=())
    with pytest.raises(BagError, match="no camera image topic"):
        episode_frames(bag)


def test_camera_names_of_topics_primary_first():
    assert contract.cameras_of_topics(["/camera/wrist/image_raw", "/joint_states", "/camera/primary/image_raw",
                        "/camera/a/image_raw", "/camera/a/b/image_raw", "/camera/wrist/camera_info"]) == ["primary", "a", "wrist"]
