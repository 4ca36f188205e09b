"""A stage loads only the submodules it runs: each case imports (and builds) one part in a fresh
interpreter and checks which heavy modules ended up in ``sys.modules``.

transformers loads only when an MLLM is built, the physics library never loads in mix3d_core
(environments come through `mix3d_core.envs`), a geometry stage loads no MLLM code and the
action expert and the grounding stage load no VGGT code."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

# never in mix3d_core: robots and ROS reach the core only through its protocols
ROBOT = ("mujoco", "sim_bridge", "rclpy", "mix3d_ros")

CASES = {
    "every mix3d_core module": (
        "import importlib, pkgutil, mix3d_core\n"
        "for m in pkgutil.walk_packages(mix3d_core.__path__, 'mix3d_core.'):\n"
        "    importlib.import_module(m.name)",
        ROBOT + ("transformers", "deepspeed")),
    "the policy package": ("import mix3d_core.policy", ROBOT + ("transformers", "deepspeed")),
    "the geometry pretraining stage": (
        "import mix3d_core.pretrain.geometry",
        ROBOT + ("transformers", "mix3d_core.models.mllm", "mix3d_core.policy", "mix3d_core.train.config")),
    "the grounding pretraining stage": (
        "import mix3d_core.pretrain.grounding",
        ROBOT + ("transformers", "mix3d_core.models.vggt", "mix3d_core.policy")),
    "a built VGGT": (
        "from mix3d_core.models.vggt import VGGT, VGGTConfig; VGGT(VGGTConfig.tiny())",
        ROBOT + ("transformers", "mix3d_core.models.mllm", "mix3d_core.fusion")),
    "a built action expert": (
        "from mix3d_core.models.action_expert import ActionExpert, ActionExpertConfig; "
        "ActionExpert(ActionExpertConfig())",
        ROBOT + ("transformers", "mix3d_core.models.vggt", "mix3d_core.models.mllm")),
    # the parser also registers the ROS verbs of the `mix3d.verbs` entry points (mix3d_ros), which
    # must stay as light: registering a verb imports no ROS, no sim and no torch
    "the CLI parser": (
        "from mix3d_core.cli.main import build_parser; build_parser()",
        ("mujoco", "sim_bridge", "rclpy", "torch", "transformers")),
}


def loaded(code: str, names: tuple[str, ...]) -> list[str]:
    probe = f"{code}\nimport json, sys\nprint(json.dumps([n for n in {list(names)!r} if n in sys.modules]))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("case", list(CASES))
def test_stage_loads_only_what_it_runs(case):
    code, forbidden = CASES[case]
    assert loaded(code, forbidden) == [], f"{case} loads modules it does not run"


def test_the_probe_sees_a_loaded_module():
    """The check above can fail: building an MLLM-free part and then importing transformers shows up."""
    assert loaded("import transformers", ("transformers", "mujoco")) == ["transformers"]
