"""benchmarks/bench_sampling.py: the sweep table is read from `mix3d eval` reports, every policy is
judged by the same rule on the same grid and seeds, and held-out seeds are refused."""
from __future__ import annotations

import json

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_sampling")


def _run(tmp_path, label, scale, k, n, wins, base=3_000_000, sampling=True):
    """A fake eval.json of 2 tasks x 5 seeds; `wins` successes per task."""
    d = tmp_path / f"{label}_s{scale}_k{k}_n{n}"
    d.mkdir()
    tasks = {t: {"episodes": 5, "successes": w, "seeds": [base + 10_000 * i + j for j in range(5)]}
             for i, (t, w) in enumerate(zip(("a", "b"), wins))}
    ev = {"label": label, "tasks": tasks, "mean_latency_ms": 10.0,
          "execution": {"mode": "open_loop", "execute_steps": k, "ensemble_decay": 0.1}}
    if sampling:
        ev["sampling"] = {"noise_scale": scale, "num_steps": n}
    (d / "eval.json").write_text(json.dumps(ev))
    return str(d)


def test_best_cell_per_policy_by_one_rule(bench, tmp_path):
    runs = [_run(tmp_path, "g", 1.0, 8, 4, (1, 1)), _run(tmp_path, "g", 0.0, 4, 4, (3, 2)),
            _run(tmp_path, "g", 0.0, 8, 8, (2, 1)), _run(tmp_path, "g", 0.0, 8, 4, (3, 2)),
            _run(tmp_path, "n", 0.0, 4, 4, (0, 1)), _run(tmp_path, "n", 0.0, 8, 8, (0, 0)),
            _run(tmp_path, "n", 0.0, 8, 4, (0, 1)), _run(tmp_path, "n", 1.0, 8, 4, (1, 0))]  # baseline last
    out = tmp_path / "sweep.json"
    assert bench.main(["--eval", *runs, "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    g, n = r["policies"]["g"], r["policies"]["n"]
    # gated: s0_k4_n4 and s0_k8_n4 tie at 5 / 10; the one with fewer policy calls (k 8) wins
    assert g["best"] == "s0_k8_n4" and g["best_minus_baseline"] == pytest.approx(0.3)
    assert g["cells"]["s0_k4_n4"]["successes"] == 5 and g["cells"]["s0_k4_n4"]["episodes"] == 10
    lo, hi = g["cells"]["s0_k4_n4"]["ci95"]
    assert lo < 0.5 < hi
    # none: a tie with the baseline keeps the baseline
    assert n["best"] == "s1_k8_n4" and n["best_minus_baseline"] == 0
    assert r["seeds"] == {"count": 10, "first": 3_000_000, "last": 3_010_004}


def test_refuses_unequal_grids_seeds_and_held_out_seeds(bench, tmp_path):
    a = _run(tmp_path, "g", 1.0, 8, 4, (1, 1))
    with pytest.raises(SystemExit, match="same grid"):
        bench.main(["--eval", a, _run(tmp_path, "g", 0.0, 4, 4, (1, 1)), _run(tmp_path, "n", 1.0, 8, 4, (0, 0))])
    with pytest.raises(SystemExit, match="same seeds"):
        bench.main(["--eval", a, _run(tmp_path, "m", 1.0, 8, 4, (0, 0), base=4_000_000)])
    held = _run(tmp_path, "h", 1.0, 8, 4, (0, 0), base=1_000_000)
    with pytest.raises(SystemExit, match="held-out seeds"):
        bench.main(["--eval", held])
    with pytest.raises(SystemExit, match="no 'sampling' record"):
        bench.main(["--eval", _run(tmp_path, "old", 1.0, 8, 4, (0, 0), sampling=False)])


def test_previous_cells_join_the_grid_and_must_share_the_seeds(bench, tmp_path):
    """Cells of an earlier results file join new runs' cells under one rule; other seeds are refused."""
    first = tmp_path / "first.json"
    bench.main(["--eval", _run(tmp_path, "g", 1.0, 8, 4, (1, 1)), _run(tmp_path, "g", 0.0, 8, 4, (2, 2)),
                "--out", str(first)])
    (tmp_path / "later").mkdir()
    new = _run(tmp_path / "later", "g", 0.0, 8, 2, (3, 2))
    out = tmp_path / "both.json"
    assert bench.main(["--eval", new, "--previous", f"{first}:g", "--out", str(out)]) == 0
    g = json.loads(out.read_text())["policies"]["g"]
    assert sorted(g["cells"]) == ["s0_k8_n2", "s0_k8_n4", "s1_k8_n4"]
    assert g["best"] == "s0_k8_n2" and g["best_minus_baseline"] == pytest.approx(0.3)
    assert g["cells"]["s0_k8_n4"]["from"] == str(first) and "from" not in g["cells"]["s0_k8_n2"]
    with pytest.raises(SystemExit, match="no policy 'x'"):
        bench.main(["--eval", new, "--previous", f"{first}:x"])
    (tmp_path / "other").mkdir()
    elsewhere = _run(tmp_path / "other", "g", 0.0, 8, 2, (3, 2), base=4_000_000)
    with pytest.raises(SystemExit, match="other seeds"):
        bench.main(["--eval", elsewhere, "--previous", f"{first}:g"])
