"""Typed node parameters: declared with type, default, description, and validated on read.

Each node lists its parameters as `Param`s; `declare_params(node, specs)` declares them with an
rclpy `ParameterDescriptor` (type, description, ranges) and returns the validated values as a
dict. A bad value raises `ParamError` naming the parameter, which the node's entry point turns
into exit code 2 with that message.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

_TYPES = {bool: "PARAMETER_BOOL", int: "PARAMETER_INTEGER", float: "PARAMETER_DOUBLE",
          str: "PARAMETER_STRING", "str[]": "PARAMETER_STRING_ARRAY", "float[]": "PARAMETER_DOUBLE_ARRAY"}


class ParamError(ValueError):
    """A node parameter is missing or invalid (the message names it)."""


@dataclass(frozen=True)
class Param:
    name: str
    type: Any                      # bool, int, float, str, "str[]" or "float[]"
    default: Any
    description: str
    min: float | None = None
    max: float | None = None
    choices: Sequence[Any] | None = None
    required: bool = False         # an empty default is an error (e.g. checkpoint)
    check: Callable[[Any], str | None] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        if self.type not in _TYPES:
            raise ValueError(f"Param {self.name}: unsupported type {self.type!r}")

    def validate(self, value: Any) -> Any:
        if self.type == "str[]":
            value = list(value or [])
            if not all(isinstance(v, str) for v in value):
                raise ParamError(f"parameter '{self.name}' must be a list of strings, got {value!r}")
        elif self.type == "float[]":
            value = list(value if value is not None else [])
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                raise ParamError(f"parameter '{self.name}' must be a list of numbers, got {value!r}")
            value = [float(v) for v in value]
        elif self.type is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        elif not isinstance(value, self.type) or (self.type is int and isinstance(value, bool)):
            raise ParamError(f"parameter '{self.name}' must be {self.type.__name__}, got {value!r}")
        if self.required and value in ("", [], None):
            raise ParamError(f"parameter '{self.name}' is required: {self.description}")
        if self.min is not None and value < self.min:
            raise ParamError(f"parameter '{self.name}' must be >= {self.min}, got {value}")
        if self.max is not None and value > self.max:
            raise ParamError(f"parameter '{self.name}' must be <= {self.max}, got {value}")
        if self.choices is not None and value not in self.choices:
            raise ParamError(f"parameter '{self.name}' must be one of {list(self.choices)}, got {value!r}")
        if self.check is not None:
            problem = self.check(value)
            if problem:
                raise ParamError(f"parameter '{self.name}': {problem}")
        return value


def declare_params(node, specs: Sequence[Param]) -> dict[str, Any]:
    """Declare every spec on ``node`` and return ``{name: validated value}``."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

    values = {}
    for p in specs:
        desc = ParameterDescriptor(name=p.name, type=getattr(ParameterType, _TYPES[p.type]),
                                   description=p.description + (" (required)" if p.required else ""))
        if p.type is float and (p.min is not None or p.max is not None):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(p.min if p.min is not None else -1e308),
                to_value=float(p.max if p.max is not None else 1e308), step=0.0)]
        elif p.type is int and (p.min is not None or p.max is not None):
            desc.integer_range = [IntegerRange(from_value=int(p.min if p.min is not None else -2**62),
                                               to_value=int(p.max if p.max is not None else 2**62), step=0)]
        if p.choices is not None:
            desc.additional_constraints = f"one of {list(p.choices)}"
        default = p.default
        if p.type in ("str[]", "float[]") and not default:
            # rclpy types an empty list as a byte array: declare the type itself (no value), so an
            # override of the right type is accepted and an unset one reads as empty
            from rclpy.parameter import Parameter

            default = Parameter.Type.STRING_ARRAY if p.type == "str[]" else Parameter.Type.DOUBLE_ARRAY
        try:
            param = node.declare_parameter(p.name, default, desc)
        except Exception as exc:  # rclpy rejects out-of-range or wrongly typed overrides
            raise ParamError(f"parameter '{p.name}': {exc}") from exc
        values[p.name] = p.validate(param.value)
    return values
