"""`mix3d <verb>` turns bad input into one line on stderr and exit status 2, the traceback only
with --debug; a bug still raises."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from mix3d_core.cli.main import EXIT_BAD_INPUT, build_parser, main, run_guarded

SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints" / "mix3d_tiny_gated"


def _one_line_error(capsys, prog: str, *words: str) -> str:
    """The error is one line, the last on stderr (libraries may print progress bars before it)."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith(f"{prog}: ")]
    assert len(lines) == 1 and err.strip().splitlines()[-1] == lines[0], err
    assert "Traceback" not in err, err
    for w in words:
        assert w in lines[0], err
    return lines[0]


def _config_edit(key, value):
    def edit(ckpt: Path) -> None:
        cfg = json.loads((ckpt / "config.json").read_text())
        cfg[key] = value
        (ckpt / "config.json").write_text(json.dumps(cfg))
    return edit


def _expert_edit(ckpt: Path) -> None:
    cfg = json.loads((ckpt / "config.json").read_text())
    cfg["expert"]["horizon"] = "sixteen"
    (ckpt / "config.json").write_text(json.dumps(cfg))


def _truncate(name: str):
    def edit(ckpt: Path) -> None:
        data = (ckpt / name).read_bytes()
        (ckpt / name).write_bytes(data[: len(data) // 3])
    return edit


@pytest.mark.parametrize("edit, words", [
    (lambda c: shutil.rmtree(c), ["does not exist"]),
    (lambda c: (c / "config.json").write_text("{not json"), ["not valid JSON"]),
    (_config_edit("colour", "red"), ["unknown field(s) ['colour']"]),
    (_config_edit("fusion", "zzz"), ["zzz"]),
    (_expert_edit, ['"expert.horizon"', "sixteen"]),
    (lambda c: _config_edit("expert", None)(c) or None, ['"expert"']),
    (_truncate("model.safetensors"), ["model.safetensors"]),
    (_truncate("mllm/model.safetensors"), []),
    (lambda c: (c / "stats.json").write_text("[1, 2"), ["stats.json"]),
])
def test_corrupt_checkpoint_is_one_line_and_exit_2(tmp_path, capsys, edit, words):
    if not SHIPPED.is_dir():
        pytest.skip("no shipped checkpoint")
    ckpt = tmp_path / "ckpt"
    shutil.copytree(SHIPPED, ckpt)
    edit(ckpt)
    rc = main(["eval", "--ckpt", str(ckpt), "--episodes", "1", "--tasks", "carrot_on_plate",
               "--out", str(tmp_path / "out")])
    assert rc == EXIT_BAD_INPUT
    _one_line_error(capsys, "mix3d eval", *words)


def test_debug_shows_the_traceback_before_or_after_the_verb(tmp_path, capsys):
    for argv in (["--debug", "bag-info", str(tmp_path / "nope")], ["bag-info", str(tmp_path / "nope"), "--debug"]):
        assert main(argv) == EXIT_BAD_INPUT
        err = capsys.readouterr().err
        assert "Traceback" in err and err.strip().splitlines()[-1].startswith("mix3d bag-info: "), err


def test_verb_systemexit_message_is_exit_2(tmp_path, capsys):
    assert main(["eval", "--expert", "--tasks", "no_such_task", "--out", str(tmp_path)]) == EXIT_BAD_INPUT
    _one_line_error(capsys, "mix3d eval", "unknown task(s) ['no_such_task']")


@pytest.mark.parametrize("args, words", [
    (["--config", "MISSING"], ["MISSING"]),
    (["--config", "BAD_YAML"], []),
    (["--set", "no_such_key=1"], ["no_such_key"]),
    (["--fusion", "zzz"], ["zzz"]),
    (["--set", "lr_expert=fast"], ["lr_expert"]),
])
def test_train_config_errors_are_one_line(tmp_path, capsys, args, words):
    bad = tmp_path / "bad.yaml"
    bad.write_text("lr_expert: [1, 2\nfoo: {")
    args = [str(tmp_path / "missing.yaml") if a == "MISSING" else str(bad) if a == "BAD_YAML" else a for a in args]
    rc = main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "out"), *args])
    assert rc == EXIT_BAD_INPUT
    _one_line_error(capsys, "mix3d train", *[str(tmp_path / "missing.yaml") if w == "MISSING" else w for w in words])


def test_train_on_only_bad_bags_is_one_line(tmp_path, capsys):
    data = tmp_path / "bags"
    for name, files in {"a": {"metadata.yaml": b"garbage: ["}, "b": {"b_0.mcap": b"\x89MCAP0\r\n" + b"x" * 50}}.items():
        (data / name).mkdir(parents=True)
        for f, content in files.items():
            (data / name / f).write_bytes(content)
    rc = main(["train", "--data", str(data), "--out", str(tmp_path / "out"), "--max-steps", "1"])
    assert rc == EXIT_BAD_INPUT
    _one_line_error(capsys, "mix3d train", "no readable episode bags", "skipped")


def test_a_bug_is_not_hidden():
    def boom():
        raise RuntimeError("a bug")
    with pytest.raises(RuntimeError, match="a bug"):
        run_guarded("mix3d x", boom)


def test_help_documents_the_exit_status():
    text = build_parser().format_help()
    assert "2 bad input" in text and "--debug" in text


@pytest.mark.parametrize("name", ["model.safetensors", "mllm/model.safetensors"])
def test_set_sampling_refuses_a_checkpoint_whose_weights_are_corrupt(tmp_path, capsys, name):
    """Sampling settings written into a checkpoint with truncated weights would pass for a working
    one: exit 2 naming the file, and config.json untouched."""
    if not SHIPPED.is_dir():
        pytest.skip("no shipped checkpoint")
    ckpt = tmp_path / "ckpt"
    shutil.copytree(SHIPPED, ckpt)
    _truncate(name)(ckpt)
    before = (ckpt / "config.json").read_text()
    assert main(["set-sampling", str(ckpt), "--num-steps", "6"]) == EXIT_BAD_INPUT
    _one_line_error(capsys, "mix3d set-sampling", name.rsplit("/", 1)[-1])
    assert (ckpt / "config.json").read_text() == before


def test_bag_info_on_a_truncated_bag_is_exit_2(tmp_path, capsys):
    """The first 100 bytes of a recorded bag hold no complete message: an error, not an empty bag."""
    from mix3d_core.data.synthetic import write_episode

    bag = Path(write_episode(tmp_path / "bags", "ep0"))
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:100])
    assert main(["bag-info", str(bag)]) == EXIT_BAD_INPUT
    assert "no complete message" in capsys.readouterr().err
