"""The training provenance (`training.json` data_seeds) covers every bag the dataset trains on."""
from __future__ import annotations

from mix3d_core.data.dataset import find_bags
from mix3d_core.data.synthetic import write_episode
from mix3d_core.train.run import data_provenance


def test_seeds_of_plain_and_symlinked_bags(tmp_path):
    # demos collected in two runs, then gathered into one training folder of symlinks
    for run, seeds in (("a", (3, 4)), ("b", (7,))):
        for s in seeds:
            write_episode(tmp_path / run, f"ep{s}", steps=4, hw=(16, 16), seed=s)
    gathered = tmp_path / "all"
    gathered.mkdir()
    for bag in [*find_bags(tmp_path / "a"), *find_bags(tmp_path / "b")]:
        (gathered / bag.name).symlink_to(bag.resolve(), target_is_directory=True)
    (gathered / "notes.txt").write_text("not a bag")

    assert data_provenance(str(tmp_path / "a"))["data_seeds"] == [3, 4]
    prov = data_provenance(str(gathered))
    assert len(find_bags(gathered)) == 3  # the dataset trains on all three ...
    assert prov["data_seeds"] == [3, 4, 7]  # ... so all three seeds are protected from evaluation
    assert [e["bag"] for e in prov["episodes"]] == ["ep3", "ep4", "ep7"]
    assert data_provenance(str(tmp_path / "missing"))["data_seeds"] == []
    # two collections named directly (`mix3d train --data a b`) are covered the same way
    both = data_provenance([str(tmp_path / "a"), str(tmp_path / "b")])
    assert both["data_seeds"] == [3, 4, 7] and both["data"] == [str(tmp_path / "a"), str(tmp_path / "b")]
