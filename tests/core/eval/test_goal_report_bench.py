"""benchmarks/goal_report.py: each goal's verdict and shortfall come from the results files."""
from __future__ import annotations

import json

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("goal_report")


def _eval(rates: dict[str, float], mean: float) -> dict:
    tasks = {t: {"success_rate": r, "ci95": [max(0.0, r - 0.1), r + 0.1]} for t, r in rates.items()}
    return {"episodes_per_task": 50, "seed_base": 1_000_000,
            "policies": {"3D-Mix (gated)": {"mean_success_rate": mean, "tasks": tasks}},
            "gated_minus_none_mean_success": 0.2, "gated_minus_none_ci95": [0.1, 0.3], "gated_vs_none_z": 5.0}


def test_missed_goals_say_by_how_much(bench, tmp_path):
    ev = tmp_path / "eval.json"
    ev.write_text(json.dumps(_eval({"a": 0.30, "b": 0.22}, 0.26)))
    probe = tmp_path / "probe.json"
    probe.write_text(json.dumps({"sources": {"policy:runs/p": {"probe": {"source_cm": 2.25, "target_cm": 1.2}}}}))
    ros = tmp_path / "ros.json"
    ros.write_text(json.dumps({"p_same_seeds": 0.14, "ros": {}, "inprocess_same_seeds": {}}))
    out = tmp_path / "goals.json"
    assert bench.main(["--eval", str(ev), "--probe", str(probe), "--ros", str(ros),
                       "--limit", "L (file x)", "--out", str(out)]) == 0
    r = json.loads(out.read_text())
    g = r["goals"]
    assert g["heldout_mean_success"]["met"] is False and g["heldout_mean_success"]["short_by"] == pytest.approx(0.24)
    assert g["heldout_every_task"]["met"] is False
    assert g["heldout_every_task"]["tasks"]["a"]["met"] is True
    assert g["heldout_every_task"]["tasks"]["b"]["short_by"] == pytest.approx(0.03)
    assert g["fused_probe"]["source_object_cm"]["short_by"] == pytest.approx(0.75)
    assert g["fused_probe"]["target_object_cm"]["met"] is True and g["fused_probe"]["met"] is False
    assert g["ros_consistent"]["met"] is True and g["gated_minus_none"]["met"] is True
    assert r["missed"] == ["heldout_mean_success", "heldout_every_task", "fused_probe"]
    assert r["limits"] == ["L (file x)"]


def test_met_goals_have_no_shortfall(bench, tmp_path):
    ev = tmp_path / "eval.json"
    ev.write_text(json.dumps(_eval({"a": 0.6, "b": 0.5}, 0.55)))
    assert bench.main(["--eval", str(ev), "--out", str(tmp_path / "g.json")]) == 0
    r = json.loads((tmp_path / "g.json").read_text())
    assert r["missed"] == [] and r["goals"]["heldout_mean_success"]["short_by"] == 0.0


def test_unreadable_result_is_a_clear_error(bench, tmp_path):
    with pytest.raises(SystemExit, match="cannot read"):
        bench.main(["--eval", str(tmp_path / "missing.json")])
