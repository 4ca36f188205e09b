"""Recovery demos: the steps whose executed action was not the label (`mix3d.altered_steps` in
metadata.yaml) are flagged in the bag's index, and a training chunk's mask ends right after the
first one in its window; bags without the key train exactly as before."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from mix3d_core import contract
from mix3d_core.data import BagDataset, DatasetConfig, synthetic
from mix3d_core.data.bag_reader import BagError
from mix3d_core.data.episode_index import build_index

HW = (16, 16)


def _with_altered(bag, value: str):
    meta_file = bag / "metadata.yaml"
    meta = yaml.safe_load(meta_file.read_text())
    meta["rosbag2_bagfile_information"].setdefault("custom_data", {})["mix3d.altered_steps"] = value
    meta_file.write_text(yaml.safe_dump(meta))
    return bag


def test_altered_steps_are_flagged_and_end_the_chunk_after_them(tmp_path):
    bag = _with_altered(synthetic.write_episode(tmp_path / "d", "ep", steps=8, hw=HW), "2,5")
    idx = build_index(bag, contract.DEFAULT_CAMERAS, 0, cache=False)
    assert np.flatnonzero(idx.altered).tolist() == [2, 5]
    ds = BagDataset([tmp_path / "d"], DatasetConfig(image_size=HW, chunk_len=4, cache_index=False))
    masks = [ds.action_window(0, t)[1].tolist() for t in range(8)]
    assert masks[0] == [True, True, True, False]    # steps 0, 1, 2: the label at 2 is still the plan
    assert masks[2] == [True, False, False, False]  # from an altered step only its own label
    assert masks[3] == [True, True, True, False]    # 3, 4, 5
    assert masks[6] == [True, True, False, False]   # 6, 7, then past the episode end
    np.testing.assert_allclose(ds.action_window(0, 0)[0], np.stack([synthetic.action(s) for s in range(4)]),
                               atol=1e-6)  # the actions themselves are unchanged


def test_no_key_or_an_empty_list_alters_nothing_and_a_bad_list_is_refused(tmp_path):
    plain = synthetic.write_episode(tmp_path, "plain", steps=4, hw=HW)
    assert not build_index(plain, contract.DEFAULT_CAMERAS, 0, cache=False).altered.any()
    empty = _with_altered(synthetic.write_episode(tmp_path, "empty", steps=4, hw=HW), "")
    assert not build_index(empty, contract.DEFAULT_CAMERAS, 0, cache=False).altered.any()
    for name, value in (("words", "two,5"), ("beyond", "1,9")):
        bad = _with_altered(synthetic.write_episode(tmp_path, name, steps=4, hw=HW), value)
        with pytest.raises(BagError, match="altered_steps"):
            build_index(bad, contract.DEFAULT_CAMERAS, 0, cache=False)
