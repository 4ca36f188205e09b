"""import-lerobot of a dataset of another arm: a 6-joint arm with 6-D joint-position actions and
LeRobot's dict-style names imports with its own names (it used to fail with "action dim 6 != 7
joint names" and leave a partial bag), every bag records the embodiment built from the features,
and a failed import leaves no bag. Export names its features from the bags' embodiment."""
from __future__ import annotations

import json

import numpy as np
import pytest
from embodiment_kit import SO101_JOINTS, SO101_LIKE

from mix3d_core.contract import WIDOWX
from mix3d_core.data import BagDataset, DatasetConfig, synthetic
from mix3d_core.data.bag_reader import read_embodiment
from mix3d_core.data.lerobot import export_lerobot, import_lerobot

HW = (24, 32)
CAMS = ("front", "wrist")
POS = [f"{j}.pos" for j in SO101_JOINTS]  # how LeRobot's SO-101 names its motors


@pytest.fixture
def so101_dataset(tmp_path):
    """A LeRobot v3 dataset of the SO-101-like arm, names in LeRobot's dict style."""
    for i, steps in enumerate((4, 3)):
        synthetic.write_episode(tmp_path / "bags", f"ep{i}", steps=steps, hw=HW, embodiment=SO101_LIKE, seed=i)
    info = export_lerobot(tmp_path / "bags", tmp_path / "lr", camera_names=CAMS)
    assert info["fps"] == 30 and info["robot_type"] == "so101_like"
    assert info["features"]["action"]["names"] == list(SO101_JOINTS) == info["features"]["observation.state"]["names"]
    info["robot_type"] = "so101_follower"
    for key in ("observation.state", "action"):
        info["features"][key]["names"] = {"motors": POS}
    (tmp_path / "lr" / "meta" / "info.json").write_text(json.dumps(info))
    return tmp_path / "lr"


def test_a_six_joint_dataset_imports_with_its_own_names(so101_dataset, tmp_path):
    bags = import_lerobot(so101_dataset, tmp_path / "back")
    assert [b.name for b in bags] == ["ep0", "ep1"]
    emb = read_embodiment(bags[0])
    assert emb.name == "so101_follower" and emb.action.kind == "joint_pos"
    assert emb.action_names == tuple(POS) == emb.state_names and emb.action.targets == tuple(POS)
    assert emb.camera_names == CAMS and [(c.width, c.height) for c in emb.cameras] == [(32, 24)] * 2
    assert emb.control_hz == 30.0 and emb.gripper_range is None
    ds = BagDataset(tmp_path / "back", DatasetConfig(camera_names=CAMS, image_size=HW, chunk_len=2))
    assert len(ds) == 7 and ds.embodiment == emb
    s = ds[1]
    np.testing.assert_allclose(s["state"].numpy(), synthetic.state(1, 6), atol=1e-6)
    np.testing.assert_allclose(s["actions"][0].numpy(), synthetic.action(1, 6), atol=1e-6)
    # the limits are what the data span
    states = np.concatenate([e.state for e in ds.episodes])
    assert [j.lower for j in emb.joints] == pytest.approx(states.min(0).tolist(), abs=1e-6)


def test_a_failed_import_leaves_no_bag(so101_dataset, tmp_path):
    import pyarrow.parquet as pq

    path = so101_dataset / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    rows = pq.read_table(path).to_pylist()
    rows[1]["videos/observation.images.front/from_timestamp"] = 99.0  # episode 1 points past the video
    import pyarrow as pa

    pq.write_table(pa.Table.from_pylist(rows), path)
    with pytest.raises(ValueError, match=r"video observation.images.front has no frame .* for episode 1"):
        import_lerobot(so101_dataset, tmp_path / "back")
    assert not (tmp_path / "back").exists()  # episode 0 had been written: not left behind
    assert not [p for p in tmp_path.iterdir() if "importing" in p.name]


def test_names_that_do_not_fit_name_the_feature_and_the_dataset(so101_dataset, tmp_path):
    info_path = so101_dataset / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"]["action"]["names"] = {"motors": POS[:5]}
    info_path.write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"info.json: feature 'action' has shape \[6\] but 5 names"):
        import_lerobot(so101_dataset, tmp_path / "back")
    info["features"]["action"]["names"] = ["a", "b", "c", "d", "e", "f", "g"][:6]
    info["features"]["observation.state"]["names"] = POS[:6]
    info["features"]["action"]["shape"] = [6]
    info_path.write_text(json.dumps(info))
    bags = import_lerobot(so101_dataset, tmp_path / "ok")  # joint positions with their own names
    assert read_embodiment(bags[0]).action_names == tuple("abcdef")
    assert not (tmp_path / "back").exists()


def test_a_widowx_export_reads_back_as_the_widowx(tmp_path):
    synthetic.write_episode(tmp_path / "bags", "ep", steps=3, hw=HW)
    export_lerobot(tmp_path / "bags", tmp_path / "lr")
    assert read_embodiment(import_lerobot(tmp_path / "lr", tmp_path / "back")[0]) == \
        WIDOWX.with_cameras(WIDOWX.camera_names, {"primary": (32, 24), "wrist": (32, 24)})


def test_export_refuses_bags_of_two_robots(tmp_path):
    synthetic.write_episode(tmp_path / "bags", "so", steps=3, hw=HW, embodiment=SO101_LIKE)
    synthetic.write_episode(tmp_path / "bags", "wx", steps=3, hw=HW, cameras=CAMS)
    with pytest.raises(ValueError, match="mix two robots.*'so101_like'.*'widowx_250s_sim'"):
        export_lerobot(tmp_path / "bags", tmp_path / "lr", camera_names=CAMS)
