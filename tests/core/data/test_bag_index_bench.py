"""benchmarks/bench_bag_index.py: indexes the same bags under both YAML loaders and reports the ratio."""
from __future__ import annotations

import json


def test_the_benchmark_times_both_loaders_on_the_same_bags(load_benchmark, tmp_path, capsys):
    bench = load_benchmark("bench_bag_index")
    out = tmp_path / "r.json"
    assert bench.main(["--bags", "4", "--repeats", "2", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res == json.loads(capsys.readouterr().out)
    assert res["bags"] == 4 and res["baseline"] == "pure_python"
    assert {k: len(v) for k, v in res["seconds_per_pass"].items()} == {"libyaml": 2, "pure_python": 2}
    assert res["speedup"] > 0 and set(res["bags_per_s"]) == {"libyaml", "pure_python"}
