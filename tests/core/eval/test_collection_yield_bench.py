"""benchmarks/collection_yield.py: per-task success and driven steps, read from bags' metadata."""
from __future__ import annotations

import pytest
import yaml


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("collection_yield")


def _bag(root, name, **custom):
    (root / name).mkdir(parents=True)
    meta = {"rosbag2_bagfile_information": {"custom_data": {f"mix3d.{k}": v for k, v in custom.items()}}}
    (root / name / "metadata.yaml").write_text(yaml.safe_dump(meta))


def test_counts_across_folders_per_task(bench, tmp_path):
    kept, failed = tmp_path / "kept", tmp_path / "failed"
    _bag(kept, "a0", task="a", success="true", driver_steps="4", driver_policy="p", driver_prob="0.75")
    _bag(kept, "a1", task="a", success="true", driver_steps="8", driver_policy="p", driver_prob="0.75")
    _bag(failed, "a2", task="a", success="false", driver_steps="12", driver_policy="p", driver_prob="0.75")
    _bag(kept, "b0", task="b", success="true", driver_steps="2", driver_policy="p", driver_prob="0.75")
    (kept / "notabag").mkdir()
    out = bench.summarize([kept, failed])
    assert out["all"] == {"episodes": 4, "successes": 3, "success_rate": 0.75, "median_driver_steps": 6.0}
    assert out["tasks"]["a"]["successes"] == 2 and out["tasks"]["a"]["episodes"] == 3
    assert out["settings"] == [{"driver_policy": "p", "driver_prob": "0.75"}]
    with pytest.raises(SystemExit, match="no bags"):
        bench.summarize([tmp_path / "failed" / "a2"])
