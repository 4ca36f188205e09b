"""The robot parameters of every node that reads `/joint_states` (camera_node, the policy stages)
and the state reader they make: one definition, so all of them check a joint state alike.

The robot is an embodiment (`mix3d_core.contract.Embodiment`): a policy stage's is its
checkpoint's, camera_node's the `embodiment` parameter's (default the WidowX). The state vector is
assembled by the embodiment's state layout, joints matched by name (`StateAssembler`).
`joint_names` / `joint_lower` / `joint_upper` override it for a robot whose joint names differ
from its checkpoint's (the state's order is then theirs).
"""
from __future__ import annotations

from mix3d_core.contract import WIDOWX, Embodiment, load_embodiment
from mix3d_core.processor.state import StateAssembler
from mix3d_ros.input_guard import JointMapper
from mix3d_ros.nodes.params import Param, ParamError

JOINT_PARAMS = (
    Param("embodiment", str, "", "the robot: a registered embodiment name or a JSON/YAML file of one. A policy "
          "stage checks it against its checkpoint's at start (empty: trusts the checkpoint's, and checks the "
          "robot's own announcement on /mix3d/embodiment); camera_node reads its cameras and joints (empty: "
          "the WidowX)"),
    Param("joint_names", "str[]", [], "override: joints of the policy state, in its order (empty = the "
          "embodiment's state layout); /joint_states is mapped by name"),
    Param("joint_lower", "float[]", [], "override: lower joint limits (rad or m), per joint_names"),
    Param("joint_upper", "float[]", [], "override: upper joint limits (rad or m), per joint_names"),
    Param("joint_limit_margin", float, 0.1, "states beyond a limit by more than this are dropped", min=0.0),
)


def param_embodiment(p: dict, default: Embodiment | None = WIDOWX) -> Embodiment | None:
    """The `embodiment` parameter's robot (``default`` when it is empty); ParamError naming it."""
    if not p["embodiment"]:
        return default
    try:
        return load_embodiment(p["embodiment"])
    except (ValueError, KeyError, OSError) as exc:
        raise ParamError(f"parameter 'embodiment': {exc}") from exc


def joint_mapper(p: dict, spec: Embodiment, policy_state: bool = True):
    """The node's state reader: ``(names, positions, velocities=None) -> state [d_s]`` or
    `Rejected`; by `spec`'s layout, or by the joint_* overrides (ParamError naming them; for a
    policy's state, ``policy_state``, as many as its state has: camera_node only checks)."""
    names = p["joint_names"]
    if not names:
        return StateAssembler(spec, p["joint_limit_margin"])
    if policy_state and len(names) != spec.state_dim:
        raise ParamError(f"parameter 'joint_names' has {len(names)} joints, the state of embodiment "
                         f"'{spec.name}' has {spec.state_dim}")
    try:
        mapper = JointMapper(names, p["joint_lower"], p["joint_upper"], p["joint_limit_margin"])
    except ValueError as exc:
        raise ParamError(f"parameters 'joint_names' / 'joint_lower' / 'joint_upper': {exc}") from exc
    return lambda n, q, v=None: mapper(n, q)
