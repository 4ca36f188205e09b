"""The joint parameters of every node that reads `/joint_states` (camera_node, the policy stages)
and the `JointMapper` they make: one definition, so all of them check a joint state alike."""
from __future__ import annotations

from mix3d_ros.input_guard import WX250S_JOINTS, WX250S_LOWER, WX250S_UPPER, JointMapper
from mix3d_ros.nodes.params import Param, ParamError

JOINT_PARAMS = (
    Param("joint_names", "str[]", list(WX250S_JOINTS), "joints of the policy state, in its order; "
          "/joint_states is mapped by name"),
    Param("joint_lower", "float[]", list(WX250S_LOWER), "lower joint limits (rad or m), per joint_names"),
    Param("joint_upper", "float[]", list(WX250S_UPPER), "upper joint limits (rad or m), per joint_names"),
    Param("joint_limit_margin", float, 0.1, "states beyond a limit by more than this are dropped", min=0.0),
)


def joint_mapper(p: dict, state_dim: int | None = None) -> JointMapper:
    """The node's JointMapper from its parameters (ParamError naming them when they are wrong)."""
    names = p["joint_names"]
    if state_dim is not None and len(names) != state_dim:
        raise ParamError(f"parameter 'joint_names' has {len(names)} joints, the policy state has {state_dim}")
    try:
        return JointMapper(names, p["joint_lower"], p["joint_upper"], p["joint_limit_margin"])
    except ValueError as exc:
        raise ParamError(f"parameters 'joint_names' / 'joint_lower' / 'joint_upper': {exc}") from exc
