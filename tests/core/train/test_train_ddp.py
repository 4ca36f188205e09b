"""Two-process torchrun on CPU (gloo): gradients are averaged and match one process."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

WORKER = Path(__file__).with_name("ddp_worker.py")


def _env() -> dict[str, str]:
    env = dict(os.environ, OMP_NUM_THREADS="1", GLOO_SOCKET_IFNAME="lo")
    for key in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        env.pop(key, None)
    return env


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, f"{cmd} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"


@pytest.mark.slow
def test_two_process_ddp_matches_single_process(tmp_path):
    from mix3d_core.data.synthetic import write_episode

    bags = tmp_path / "bags"
    for i in range(2):
        write_episode(bags, f"ep{i}", steps=4, hw=(32, 32), seed=i)
    _run([sys.executable, str(WORKER), "--out", str(tmp_path), "--global-batch", "4", "--steps", "2"])
    _run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
          str(WORKER), "--out", str(tmp_path), "--global-batch", "4", "--steps", "2",
          "--real-data", str(bags)])

    single = load_file(str(tmp_path / "rank0_w1.safetensors"))
    r0 = load_file(str(tmp_path / "rank0_w2.safetensors"))
    r1 = load_file(str(tmp_path / "rank1_w2.safetensors"))
    assert r0.keys() == r1.keys()
    # gradients were all-reduced: both ranks hold bit-identical weights (toy and real policy)
    for k in r0:
        assert torch.equal(r0[k], r1[k]), f"ranks disagree on {k}"
    assert any(k.startswith("real.") for k in r0)
    # same global batch -> same loss and the same update as one process (up to float order)
    s_json = json.loads((tmp_path / "rank0_w1.json").read_text())
    d_json = json.loads((tmp_path / "rank0_w2.json").read_text())
    assert d_json["toy_losses"] == pytest.approx(s_json["toy_losses"], rel=1e-5, abs=1e-6)
    for k, v in single.items():
        assert torch.allclose(v, r0[k], atol=1e-6, rtol=1e-5), f"DDP update differs from 1 process on {k}"
    # and the step really moved the weights (the comparison is not trivially true)
    torch.manual_seed(0)
    sys.path.insert(0, str(WORKER.parent))
    from ddp_worker import ToyPolicy  # noqa: PLC0415

    init = ToyPolicy().state_dict()
    assert not torch.allclose(init["expert.weight"], single["toy.expert.weight"])
    assert torch.equal(init["vggt.weight"], single["toy.vggt.weight"])  # frozen stays frozen
    assert all(map(lambda x: x == x, d_json["real_losses"]))  # finite (no NaN) on the real policy
