"""The `policy` section of a training config: flat ``a.b`` overrides -> a typed PolicyConfig.

Every config layer (preset file, ``--config`` files, ``--set policy.a.b=value``) adds to one flat
mapping of dotted keys; after the last layer it becomes a PolicyConfig through the policy preset
(`mix3d_core.policy.config.preset`): top-level keys (``style``, ``fusion``, ...) go to the preset,
so what it derives from them (the expert's depth, a fusion scheme's needs) follows, and
``expert.* / mllm.* / vggt.*`` keys override fields of those sub-configs.

Migration of train configs written before the policy was typed (a train_config.yaml of an older
run loads unchanged): top-level ``fusion`` is ``policy.fusion``, top-level ``vggt_checkpoint`` is
``policy.vggt_path`` (``""`` = none), and ``policy.expert_kw.*`` is ``policy.expert.*``.
"""
from __future__ import annotations

import difflib
from collections.abc import Mapping
from typing import Any

from mix3d_core.dataclass_dict import ConfigFieldError, convert, field_hints

# old top-level TrainConfig keys -> their policy field (the one place they live now)
LEGACY_KEYS = {"fusion": "fusion", "vggt_checkpoint": "vggt_path"}
SECTIONS = ("expert", "mllm", "vggt")
_SECTION_ALIASES = {"expert_kw": "expert", "mllm_kw": "mllm", "vggt_kw": "vggt"}
# fields whose value is one whole object, set and saved as such (the robot: a saved config's
# `policy.embodiment`), not a section of separately overridable keys
_WHOLE = ("embodiment",)


class PolicyOverrideError(ValueError):
    """A bad policy override; the message names the dotted key."""


def flatten(value: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"mllm": {"model_dir": x}, "style": "pi"}`` -> ``{"mllm.model_dir": x, "style": "pi"}``."""
    out: dict[str, Any] = {}
    for key, v in value.items():
        key = f"{prefix}{key}"
        head, dot, rest = key.partition(".")
        key = f"{_SECTION_ALIASES.get(head, head)}{dot}{rest}"
        if isinstance(v, Mapping) and key not in _WHOLE:
            out.update(flatten(v, f"{key}."))
        else:
            out[key] = v
    return out


def legacy_value(key: str, value: Any) -> tuple[str, Any]:
    """(policy key, value) of an old top-level train key."""
    if key == "vggt_checkpoint" and value in ("", None):
        return LEGACY_KEYS[key], None
    return LEGACY_KEYS[key], value


def build_policy_config(preset_name: str, flat: Mapping[str, Any]):
    """PolicyConfig of `preset_name` with the dotted overrides `flat`, values coerced leniently
    (they come from YAML files and the command line)."""
    from mix3d_core.models.action_expert import ActionExpertConfig
    from mix3d_core.models.mllm.config import MLLMConfig
    from mix3d_core.models.vggt.vggt import VGGTConfig
    from mix3d_core.policy.config import PRESET_SPECS, PolicyConfig, preset

    classes = {"expert": ActionExpertConfig, "mllm": MLLMConfig, "vggt": VGGTConfig}
    top_hints = {k: v for k, v in field_hints(PolicyConfig).items() if k not in SECTIONS}
    top: dict[str, Any] = {}
    sections: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    for key, value in flat.items():
        head, _, rest = key.partition(".")
        if rest:
            if head not in SECTIONS or "." in rest:
                raise PolicyOverrideError(f"policy.{key}: only policy.<field> and policy.expert.<field> / "
                                          f"policy.mllm.<field> / policy.vggt.<field> can be set")
            hints = field_hints(classes[head])
            if rest not in hints:
                close = difflib.get_close_matches(rest, list(hints), n=1)
                hint = f" (did you mean policy.{head}.{close[0]}?)" if close else ""
                raise PolicyOverrideError(f"unknown policy field policy.{key}{hint}")
            sections[head][rest] = _coerce(f"policy.{key}", value, hints[rest])
        elif key in top_hints:
            top[key] = _coerce(f"policy.{key}", value, top_hints[key])
        else:
            close = difflib.get_close_matches(key, list(top_hints), n=1)
            hint = f" (did you mean policy.{close[0]}?)" if close else ""
            raise PolicyOverrideError(f"unknown policy field policy.{key}{hint}")
    top.pop("preset", None)  # a saved config's label; the train preset decides
    if preset_name not in PRESET_SPECS:
        raise PolicyOverrideError(f"unknown policy preset {preset_name!r} (known: {', '.join(PRESET_SPECS)})")
    try:
        return preset(preset_name, expert_kw=sections["expert"], mllm_kw=sections["mllm"],
                      vggt_kw=sections["vggt"], **top)
    except (TypeError, ValueError) as exc:
        raise PolicyOverrideError(f"policy overrides {sorted(flat)}: {exc}") from None


def _coerce(key: str, value: Any, hint: Any) -> Any:
    try:
        return convert(value, hint, key, lenient=True)
    except ConfigFieldError as exc:
        raise PolicyOverrideError(str(exc)) from None


__all__ = ["LEGACY_KEYS", "PolicyOverrideError", "build_policy_config", "flatten", "legacy_value"]
