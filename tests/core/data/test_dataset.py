"""Dataset windows at episode boundaries, lazy index cache, stats, split, bad-bag skipping."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from mix3d_core.data import BagDataset, DatasetConfig, collate
from mix3d_core.data import synthetic
from mix3d_core.data.episode_index import CACHE_NAME


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("corpus")
    synthetic.write_episode(root, "ep_a", steps=5, hw=(24, 32), instruction="open the drawer")
    synthetic.write_episode(root, "ep_b", steps=3, hw=(24, 32), instruction="close the drawer")
    return root


def test_windows_padding_and_masks(corpus):
    ds = BagDataset(corpus, DatasetConfig(image_size=(16, 20), chunk_len=4, cache_index=False))
    assert len(ds) == 8 and not ds.skipped
    s = ds[3]  # episode a, step 3 of 5: actions 3, 4 then two padded
    assert s["images"].shape == (2, 3, 16, 20) and s["images"].dtype == torch.float32
    assert 0.0 <= float(s["images"].min()) and float(s["images"].max()) <= 1.0
    assert s["action_mask"].tolist() == [True, True, False, False]
    np.testing.assert_allclose(s["actions"][:2].numpy(), [synthetic.action(3), synthetic.action(4)], atol=1e-6)
    np.testing.assert_allclose(s["actions"][2:].numpy(), [synthetic.action(4)] * 2, atol=1e-6)
    np.testing.assert_allclose(s["state"].numpy(), synthetic.state(3), atol=1e-6)
    assert s["instruction"] == "open the drawer"
    first_b = ds[5]  # episode b, step 0: never sees episode a's actions
    assert (first_b["episode_index"], first_b["frame_index"]) == (1, 0)
    assert first_b["action_mask"].tolist() == [True, True, True, False]
    np.testing.assert_allclose(first_b["actions"][:3].numpy(), [synthetic.action(i) for i in range(3)], atol=1e-6)
    assert first_b["instruction"] == "close the drawer"


def test_images_match_written_frames(corpus):
    ds = BagDataset(corpus, DatasetConfig(image_size=(24, 32), chunk_len=2, cache_index=False))
    img = ds[2]["images"]  # [V, 3, H, W]
    for v in range(2):
        expect = synthetic.frame(2, v, (24, 32)).astype(np.float32) / 255.0
        np.testing.assert_allclose(img[v].permute(1, 2, 0).numpy(), expect, atol=1e-6)


def test_collate_matches_policy_contract(corpus):
    ds = BagDataset(corpus, DatasetConfig.tiny())
    batch = collate([ds[i] for i in range(3)])
    assert batch["images"].shape == (3, 2, 3, 64, 64)
    assert batch["state"].shape == (3, 8) and batch["actions"].shape == (3, 4, 7)
    assert batch["action_mask"].dtype == torch.bool and batch["action_mask"].shape == (3, 4)
    assert batch["instruction"] == ["open the drawer"] * 3


def test_index_cache_and_stats(corpus):
    ds = BagDataset(corpus, DatasetConfig.tiny())
    assert (corpus / "ep_a" / CACHE_NAME).is_file()
    again = BagDataset(corpus, DatasetConfig.tiny())
    np.testing.assert_array_equal(again.episodes[0].actions, ds.episodes[0].actions)
    assert again.episodes[1].instruction == "close the drawer"
    st = ds.stats()
    acts = np.array([synthetic.action(s) for s in list(range(5)) + list(range(3))])
    np.testing.assert_allclose(st["action"].mean, acts.mean(0), atol=1e-6)
    np.testing.assert_allclose(st["action"].max, acts.max(0), atol=1e-6)
    np.testing.assert_allclose(st["state"].min, synthetic.state(0), atol=1e-6)


def test_split_by_episode(tmp_path):
    for i in range(5):
        synthetic.write_episode(tmp_path, f"ep{i}", steps=2 + i, hw=(8, 8))
    ds = BagDataset(tmp_path, DatasetConfig.tiny())
    train, val = ds.split(val_fraction=0.4, seed=1)
    assert len(val.episodes) == 2 and len(train.episodes) == 3
    names = lambda d: {e.episode_id for e in d.episodes}
    assert names(train).isdisjoint(names(val)) and names(train) | names(val) == names(ds)
    assert len(train) + len(val) == len(ds)


def test_bad_bag_is_reported_and_skipped(tmp_path):
    synthetic.write_episode(tmp_path, "good", steps=3, hw=(8, 8))
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "bad_0.mcap").write_bytes(b"\x00" * 100)
    ds = BagDataset(tmp_path, DatasetConfig.tiny())
    assert len(ds.episodes) == 1 and len(ds) == 3
    assert len(ds.skipped) == 1 and ds.skipped[0][0] == bad and "bad_0.mcap" in ds.skipped[0][1]
