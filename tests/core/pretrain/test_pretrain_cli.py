"""The start both pretraining verbs share (`cli.pretrain_common.start_run`): a rejected command
prints why, exits 2 and writes nothing."""
from __future__ import annotations

import pytest

from mix3d_core.cli.main import main


@pytest.mark.parametrize("verb", ["pretrain-geometry", "pretrain-mllm"])
def test_bad_out_and_threads_are_rejected_before_anything_is_written(verb, tmp_path, capsys):
    afile = tmp_path / "file"
    afile.write_text("x")
    assert main([verb, "--out", str(afile)]) == 2
    assert f"mix3d {verb}: --out {afile} exists and is not a directory" in capsys.readouterr().err
    assert main([verb, "--out", str(tmp_path / "o"), "--threads", "0"]) == 2
    assert "--threads must be > 0, got 0" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
