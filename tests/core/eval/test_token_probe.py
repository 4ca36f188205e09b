"""The token probe reads object locations that frozen tokens hold, and only those; the benchmark
runs end to end on a few real sim scenes."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from mix3d_core.eval.token_probe import ProbeConfig, extract_tokens, fit_probe, probe_error_cm, xy_error_cm
from mix3d_core.models.token_positions import patch_position_code

GRID, D, POS = 6, 16, 16
CELL_M = 0.05  # a 6x6 grid of 5 cm cells: a 30 x 30 cm table
CFG = ProbeConfig(d_model=32, hidden=64, steps=800, batch_size=64, eval_every=50, patience=0)


def synthetic(n: int, seed: int, informative: bool = True):
    """Two objects on a grid of tokens: object A marks its cell's channel 0, object B channel 1.
    Task 0 picks A and places at B, task 1 the other way round, so the probe needs the task too.
    Labels are the cell centres in metres. `informative=False` draws the labels independently of
    the marked cells: the tokens then say nothing about where the objects are."""
    g = np.random.default_rng(seed)
    cells = np.stack([g.choice(GRID * GRID, 2, replace=False) for _ in range(n)])   # [N, 2] (A, B)
    tokens = g.normal(0, 0.5, (n, GRID * GRID, D)).astype(np.float32)                 # [N, L, D]
    tokens[np.arange(n), cells[:, 0], 0] += 4.0
    tokens[np.arange(n), cells[:, 1], 1] += 4.0
    task = g.integers(0, 2, n)
    if not informative:
        cells = np.stack([g.choice(GRID * GRID, 2, replace=False) for _ in range(n)])
    src = np.where(task == 0, cells[:, 0], cells[:, 1])
    dst = np.where(task == 0, cells[:, 1], cells[:, 0])

    def xy(c):
        return np.stack([(c % GRID + 0.5) * CELL_M, (c // GRID + 0.5) * CELL_M], 1)

    labels = np.concatenate([xy(src), xy(dst)], 1).astype(np.float32)                # [N, 4]
    return torch.from_numpy(tokens).half(), torch.ones(n, GRID * GRID, dtype=torch.bool), task, labels


CODE = patch_position_code(1, GRID, GRID, POS)  # [L, POS]


def held_out(train, test, pos_code):
    probe = fit_probe(*train, pos_code=pos_code, num_tasks=2, cfg=CFG)
    return probe_error_cm(probe, *test[:3], test[3])


def test_probe_reads_locations_written_into_the_tokens():
    r = held_out(synthetic(800, 0), synthetic(150, 1), CODE)
    # the mean guess of a uniform 30 cm square is ~11 cm off; the cells themselves are 5 cm
    assert r["train_mean"]["source_cm"] > 8
    for k in ("source_cm", "target_cm"):
        assert r["ratio_to_mean"][k] < 0.5, r


@pytest.mark.parametrize("case", ["labels_unrelated", "no_position_code"])
def test_probe_does_not_beat_the_mean_without_location_information(case):
    """Labels unrelated to the tokens; or tokens that mark the objects but the probe gets no
    position code (attention pooling is blind to token order, so the cell is lost)."""
    informative = case == "no_position_code"
    r = held_out(synthetic(600, 0, informative), synthetic(150, 1, informative),
                 None if case == "no_position_code" else CODE)
    for k in ("source_cm", "target_cm"):
        assert r["ratio_to_mean"][k] > 0.85, r


def test_padding_is_ignored_and_extraction_pads_to_the_longest_batch():
    lengths = [3, 5, 2]
    batches = iter([(torch.full((2, n, 4), float(n)), torch.ones(2, n, dtype=torch.bool)) for n in lengths])
    tokens, mask = extract_tokens(lambda idx: next(batches), 6, batch_size=2)
    assert tokens.shape == (6, 5, 4) and tokens.dtype == torch.float16
    assert mask.sum(1).tolist() == [3, 3, 5, 5, 2, 2]
    # a probe's prediction does not change with what sits in the padded slots
    train = synthetic(40, 2)
    probe = fit_probe(*train, pos_code=CODE, num_tasks=2, cfg=ProbeConfig(steps=5, val_frac=0))
    tok, m, task, labels = synthetic(8, 3)
    m[:, -10:] = False
    noisy = tok.clone()
    noisy[:, -10:] = 100.0
    a = probe_error_cm(probe, tok, m, task, labels)["probe"]
    b = probe_error_cm(probe, noisy, m, task, labels)["probe"]
    assert a == pytest.approx(b, abs=1e-4)


def test_error_is_euclidean_cm():
    labels = np.array([[0.0, 0.0, 1.0, 1.0]], np.float32)
    e = xy_error_cm(np.array([[0.03, 0.04, 1.0, 1.0]]), labels)
    assert e["source_cm"] == pytest.approx(5.0, abs=1e-4) and e["target_cm"] == 0.0


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_token_probe")


def test_benchmark_end_to_end_on_a_few_scenes(tmp_path, bench, capsys):
    from mix3d_core.models.vggt import VGGT, VGGTConfig, save_vggt

    torch.manual_seed(0)
    save_vggt(VGGT(VGGTConfig.tiny()), tmp_path / "vggt")
    args = ["--vggt", str(tmp_path / "vggt"), "--train-scenes", "8", "--heldout-scenes", "4", "--image-size", "112",
            "--probe-steps", "3", "--cache", str(tmp_path / "cache"), "--out", str(tmp_path / "r.json"), "--quiet",
            "--note", "smoke"]
    assert bench.main(args) == 0
    r = json.loads((tmp_path / "r.json").read_text())
    assert json.loads(capsys.readouterr().out) == r
    assert set(r["sources"]) == {"vggt", "vggt+position_code"}
    assert r["train_scenes"] == 8 and r["heldout_scenes"] == 4 and r["note"] == "smoke"
    assert r["command"].startswith("python benchmarks/bench_token_probe.py --vggt")
    for s in r["sources"].values():
        assert s["tokens"] == [2 * 8 * 8, 128]  # 2 views of 8x8 patches at 112 px
        for part in ("probe", "train_mean", "ratio_to_mean"):
            assert all(math.isfinite(v) for v in s[part].values()), s
        assert s["goal_cm"] == 1.5 and isinstance(s["goal_met"], bool)
    assert r["sources"]["vggt+position_code"]["fit"]["position_code"]
    # the scenes are cached: a second run renders nothing (same result from the same cache)
    cached = list((tmp_path / "cache").glob("probe-scenes-*.npz"))
    assert len(cached) == 2
    with np.load(cached[0]) as z:
        assert {"images", "task_ids", "labels", "state"} <= set(z.files)


def test_object_readout_recovers_a_quadratic_camera_map_per_role_and_object():
    from mix3d_core.eval.token_probe import fit_object_readout, predict_object_readout, xy_error_cm

    rng = np.random.default_rng(0)
    roles = [(0, 1), (2, 1)]  # task 0: object 0 onto 1; task 1: object 2 onto 1
    n, o = 400, 3
    uv = rng.uniform(0.1, 0.9, (n, o, 2))
    task = rng.integers(0, 2, n)

    def table(uv_o, h):  # a smooth view-to-table map that depends on the object's height h
        u, v = uv_o[..., 0], uv_o[..., 1]
        return np.stack([0.3 + 0.4 * u + h * u * v, -0.2 + 0.5 * v - 0.1 * v * v + h * u], -1)

    src = np.array([table(uv[i, roles[t][0]], 0.05 * roles[t][0]) for i, t in enumerate(task)])
    tgt = table(uv[:, 1], 0.2)
    labels = np.concatenate([src, tgt], 1)
    maps = fit_object_readout(uv[:300], task[:300], labels[:300], roles)
    assert set(maps) == {(0, 0), (0, 2), (1, 1)}
    err = xy_error_cm(predict_object_readout(maps, uv[300:], task[300:], roles), labels[300:])
    assert max(err.values()) < 1e-6
    # the wrong object's position does not locate the source
    swapped = [(1, 1), (0, 1)]
    bad = xy_error_cm(predict_object_readout(fit_object_readout(uv[:300], task[:300], labels[:300], swapped),
                                             uv[300:], task[300:], swapped), labels[300:])
    assert bad["source_cm"] > 1.0
    with pytest.raises(ValueError, match="need >= 6"):
        fit_object_readout(uv[:5], task[:5], labels[:5], roles)


def test_object_head_without_a_head_is_refused_before_any_scene(tmp_path, bench, capsys):
    (tmp_path / "vggt").mkdir()
    with pytest.raises(SystemExit):
        bench.main(["--object-head", str(tmp_path / "vggt"), "--cache", str(tmp_path / "cache")])
    assert "--object-head:" in capsys.readouterr().err
    assert not (tmp_path / "cache").exists()
