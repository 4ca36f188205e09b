"""benchmarks/sweep_cells.py: each cell becomes one `mix3d eval` with that cell's sampling and
execution flags, finished cells are skipped on a rerun, and a failing cell stops the sweep."""
from __future__ import annotations

import json
import shlex
import sys

import pytest

# Stands in for `mix3d`: records its arguments as the eval.json a real run would leave, or fails
# when the cell is s0_k4_n4 and FAIL_CELL is set.
FAKE = """
import json, os, sys
from pathlib import Path
a = sys.argv[1:]
out = Path(a[a.index("--out") + 1])
if os.environ.get("FAIL_CELL") and out.name.endswith("s0_k4_n4"):
    sys.exit(3)
out.mkdir(parents=True, exist_ok=True)
(out / "eval.json").write_text(json.dumps({"argv": a}))
"""


@pytest.fixture(scope="module")
def sweep(load_benchmark):
    return load_benchmark("sweep_cells")


@pytest.fixture
def fake(tmp_path):
    f = tmp_path / "fake_mix3d.py"
    f.write_text(FAKE)
    (tmp_path / "ckpt").mkdir()
    return shlex.join([sys.executable, str(f)])


def _args(tmp_path, fake, *more):
    return ["--ckpt", str(tmp_path / "ckpt"), "--out-dir", str(tmp_path / "sw"), "--prefix", "g",
            "--mix3d", fake, *more]


def test_each_cell_runs_mix3d_eval_with_its_flags(sweep, tmp_path, fake):
    assert sweep.main(_args(tmp_path, fake, "--cells", "s0_k8_n4", "s1_k4_n2", "--", "--tasks", "a")) == 0
    argv = json.loads((tmp_path / "sw/g_s1_k4_n2/eval.json").read_text())["argv"]
    flags = dict(zip(argv[1::2], argv[2::2]))
    assert argv[0] == "eval" and argv[-2:] == ["--tasks", "a"]
    assert flags["--noise-scale"] == "1" and flags["--execute-steps"] == "4" and flags["--num-steps"] == "2"
    assert flags["--seed-base"] == "3000000" and flags["--episodes"] == "50"
    assert (tmp_path / "sw/g_s0_k8_n4/eval.json").is_file()


def test_default_grid_is_v9s_seven_cells_and_reruns_skip_finished_ones(sweep, tmp_path, fake, capsys):
    assert sweep.main(_args(tmp_path, fake)) == 0
    done = sorted(d.name for d in (tmp_path / "sw").iterdir())
    assert done == sorted(f"g_{c}" for c in sweep.V9_GRID) and len(done) == 7
    marker = tmp_path / "sw/g_s0_k8_n1/eval.json"
    marker.write_text("{}")
    capsys.readouterr()
    assert sweep.main(_args(tmp_path, fake)) == 0
    assert "7 of 7 cells done, 0 to run" in capsys.readouterr().out
    assert marker.read_text() == "{}"  # not rerun


def test_a_failing_cell_stops_the_sweep_and_a_rerun_resumes_at_it(sweep, tmp_path, fake, monkeypatch):
    cells = ["s0_k8_n4", "s0_k4_n4", "s0_k8_n2"]
    monkeypatch.setenv("FAIL_CELL", "1")
    assert sweep.main(_args(tmp_path, fake, "--cells", *cells)) == 3
    assert [d.name for d in (tmp_path / "sw").iterdir()] == ["g_s0_k8_n4"]
    monkeypatch.delenv("FAIL_CELL")
    assert sweep.main(_args(tmp_path, fake, "--cells", *cells)) == 0
    assert sorted(d.name for d in (tmp_path / "sw").iterdir()) == [f"g_{c}" for c in sorted(cells)]


def test_bad_cells_and_a_missing_checkpoint_are_refused(sweep, tmp_path, fake):
    with pytest.raises(SystemExit, match="sS_kK_nN"):
        sweep.main(_args(tmp_path, fake, "--cells", "s0_k0_n4"))
    with pytest.raises(SystemExit, match="listed twice"):
        sweep.main(_args(tmp_path, fake, "--cells", "s0_k8_n4", "s0_k8_n4"))
    with pytest.raises(SystemExit, match="not a directory"):
        sweep.main(["--ckpt", str(tmp_path / "nope"), "--out-dir", str(tmp_path), "--prefix", "g"])
    assert not (tmp_path / "sw").exists()
