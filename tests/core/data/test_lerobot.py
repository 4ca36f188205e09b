"""LeRobotDataset v3.0 export reads back with pyarrow + PyAV; import gives equivalent bags."""
from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from mix3d_core.data import BagDataset, DatasetConfig, synthetic
from mix3d_core.data.lerobot import export_lerobot, import_lerobot
from mix3d_core.data.video import read_video

HW = (32, 48)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("lr")
    synthetic.write_episode(root / "bags", "ep_a", steps=4, hw=HW, instruction="task one")
    synthetic.write_episode(root / "bags", "ep_b", steps=3, hw=HW, instruction="task two", success=False)
    return root, export_lerobot(root / "bags", root / "out", lossless=True)


def test_layout_and_tables(exported):
    root, info = exported
    out = root / "out"
    meta = json.loads((out / "meta/info.json").read_text())
    assert meta["codebase_version"] == "v3.0" and meta["fps"] == 5
    assert (meta["total_episodes"], meta["total_frames"], meta["total_tasks"]) == (2, 7, 2)
    assert meta["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert meta["features"]["observation.images.primary"]["shape"] == [HW[0], HW[1], 3]
    data = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pydict()
    assert data["episode_index"] == [0] * 4 + [1] * 3
    assert data["frame_index"] == [0, 1, 2, 3, 0, 1, 2] and data["index"] == list(range(7))
    np.testing.assert_allclose(data["action"][5], synthetic.action(1), atol=1e-6)
    np.testing.assert_allclose(data["observation.state"][2], synthetic.state(2), atol=1e-6)
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(e["dataset_from_index"], e["dataset_to_index"]) for e in eps] == [(0, 4), (4, 7)]
    tasks = pq.read_table(out / "meta/tasks.parquet").to_pydict()
    assert tasks["task"] == ["task one", "task two"] and tasks["task_index"] == [0, 1]
    stats = json.loads((out / "meta/stats.json").read_text())
    assert len(stats["action"]["mean"]) == 7 and np.array(stats["observation.images.wrist"]["mean"]).shape == (3, 1, 1)


def test_video_frames_equal(exported):
    root, _ = exported
    frames = list(read_video(root / "out/videos/observation.images.wrist/chunk-000/file-000.mp4"))
    assert len(frames) == 7
    # lossless export (h264 yuv444p qp 0): frame 5 is episode b step 1, up to RGB<->YUV rounding
    diff = np.abs(frames[5][1].astype(int) - synthetic.frame(1, 1, HW).astype(int))
    assert diff.max() <= 2
    assert frames[5][0] == pytest.approx(1.0)


def test_lossy_export_close(tmp_path, exported):
    root, _ = exported
    export_lerobot(root / "bags" / "ep_a", tmp_path / "lossy")
    frames = list(read_video(tmp_path / "lossy/videos/observation.images.primary/chunk-000/file-000.mp4"))
    diff = np.abs(frames[2][1].astype(int) - synthetic.frame(2, 0, HW).astype(int))
    assert len(frames) == 4 and diff.mean() < 3.0


def test_import_round_trip(tmp_path, exported):
    root, _ = exported
    bags = import_lerobot(root / "out", tmp_path / "bags")
    assert [b.name for b in bags] == ["ep_a", "ep_b"]
    ds = BagDataset(tmp_path / "bags", DatasetConfig(image_size=HW, chunk_len=2))
    orig = BagDataset(root / "bags", DatasetConfig(image_size=HW, chunk_len=2))
    assert len(ds) == len(orig) == 7
    for i in (0, 4, 6):
        a, b = ds[i], orig[i]
        np.testing.assert_allclose(a["actions"].numpy(), b["actions"].numpy(), atol=1e-6)
        np.testing.assert_array_equal(a["action_mask"].numpy(), b["action_mask"].numpy())
        np.testing.assert_allclose(a["images"].numpy(), b["images"].numpy(), atol=2 / 255 + 1e-6)  # yuv444p
        assert a["instruction"] == b["instruction"]
    assert ds.episodes[1].success is False and ds.episodes[0].success is True


def test_cli_verbs(tmp_path, capsys):
    from mix3d_core.cli.main import main

    synthetic.write_episode(tmp_path / "bags", "ep_c", steps=2, hw=(16, 16), seed=4)
    assert main(["bag-info", str(tmp_path / "bags" / "ep_c")]) == 0
    out = capsys.readouterr().out
    assert "/camera/wrist/image_raw" in out and "seed=4" in out and "success=True" in out
    assert "robot:    'widowx_250s_sim' (8-D state, 7-D ee_delta action" in out
    assert main(["bag-info", str(tmp_path / "missing_bag")]) == 2  # bad input: one line on stderr
    assert "missing_bag" in capsys.readouterr().err
    assert main(["export-lerobot", str(tmp_path / "bags"), str(tmp_path / "lr")]) == 0
    assert main(["import-lerobot", str(tmp_path / "lr"), str(tmp_path / "back")]) == 0
    assert (tmp_path / "back" / "ep_c" / "metadata.yaml").is_file()
