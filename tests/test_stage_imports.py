"""A stage loads only the submodules it runs: each case imports (and builds) one part in a fresh
interpreter and checks which heavy modules ended up in ``sys.modules``.

transformers loads only when an MLLM is built, the physics library never loads in mix3d_core
(environments come through `mix3d_core.envs`), a geometry stage loads no MLLM code and the
action expert and the grounding stage load no VGGT code. The split graph's geometry and action
nodes load their part of a checkpoint without transformers."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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


# the split graph's stage nodes, each loading its part of a tiny checkpoint the way the node does
# (the node module, then `load_stage_policy`): only the encoder stage may import transformers
TINY = Path(__file__).resolve().parents[1] / "checkpoints" / "mix3d_tiny_gated"
NODE_STAGES = {"geometry": "geometry_node", "action": "action_node", "encoder": "encoder_node"}


def _stage_load(stage: str) -> str:
    return (f"import mix3d_ros.nodes.{NODE_STAGES[stage]}\n"
            "from mix3d_ros.nodes.policy_stage import load_stage_policy\n"
            f"policy, _ = load_stage_policy({str(TINY)!r}, {stage!r}, threads=1)\n"
            f"assert policy.parts == {{'geometry': {{'vggt'}}, 'action': {{'expert'}}, "
            f"'encoder': {{'mllm', 'fusion'}}}}[{stage!r}], policy.parts")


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


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["geometry", "action"])
def test_a_respawned_geometry_or_action_stage_imports_no_transformers(stage):
    """transformers is most of a stage's start-up (~6 s of a respawn on 2 cores): the stages that
    run no MLLM load their part without it."""
    assert loaded(_stage_load(stage), ("transformers", "mujoco", "sim_bridge")) == []


@pytest.mark.slow
def test_the_encoder_stage_loads_transformers_on_the_same_path():
    """The same probe on the encoder stage, which builds the MLLM: transformers shows up, so the
    checks above see the loading path they claim to."""
    assert loaded(_stage_load("encoder"), ("transformers", "mujoco")) == ["transformers"]
