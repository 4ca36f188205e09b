"""One dataclass <-> plain-dict converter for every config (policy, backbones, expert, training).

Driven by the fields' type hints, so a config class needs no hand-written ``to_dict`` /
``from_dict``: nested dataclasses, ``tuple[X, ...]`` / fixed tuples, ``X | None``, ``Literal``,
``Enum`` and ``dict`` fields convert both ways. ``to_dict`` gives JSON/YAML-safe values (tuples
become lists); ``from_dict`` checks every key and value and raises :class:`ConfigFieldError`
naming the dotted field (``"expert.horizon": expected int, got "sixteen"``), because a wrong type
used to surface deep inside the model as e.g. "'<' not supported between 'str' and 'int'".

``lenient=True`` (command-line and YAML train configs) additionally accepts the spellings a
human types: "true"/"yes" for a bool, "3" or 3.0 for an int, a number for a str, one path for a
tuple of paths. Checkpoint files are read strictly: they were written by this converter.
"""
from __future__ import annotations

import dataclasses
import difflib
import enum
import json
import os
import types
import typing
from typing import Any, Literal, Mapping, TypeVar, Union

T = TypeVar("T")


class ConfigFieldError(ValueError):
    """A config key or value that does not fit its dataclass field; the message names it."""


def to_dict(obj: Any) -> Any:
    """A dataclass (or a value inside one) as plain JSON/YAML types, recursively."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def field_hints(cls: type) -> dict[str, Any]:
    """{field name: resolved type hint} of a dataclass (postponed annotations resolved)."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def from_dict(cls: type[T], data: Mapping[str, Any], *, base: T | None = None, prefix: str = "",
              lenient: bool = False) -> T:
    """`cls` from `data`; missing keys keep `base`'s values (default: the field defaults).

    Unknown keys and wrong types raise ConfigFieldError naming ``prefix + key``; the dataclass'
    own ``__post_init__`` then checks ranges and cross-field rules."""
    if not isinstance(data, Mapping):
        raise ConfigFieldError(f'"{prefix.rstrip(".") or cls.__name__}": expected an object, '
                               f"got {_show(data)}")
    hints = field_hints(cls)
    unknown = sorted(set(data) - set(hints))
    if unknown:
        close = {k: difflib.get_close_matches(k, list(hints), n=1) for k in unknown}
        hint = "".join(f" ({prefix}{k}: did you mean {prefix}{c[0]}?)" for k, c in close.items() if c)
        raise ConfigFieldError(f"unknown field(s) {[prefix + k for k in unknown]}{hint}")
    values = {}
    for name, value in data.items():
        sub_base = getattr(base, name, None) if base is not None else None
        values[name] = convert(value, hints[name], f"{prefix}{name}", lenient=lenient, base=sub_base)
    if base is not None:
        return dataclasses.replace(base, **values)
    return cls(**values)


def convert(value: Any, hint: Any, key: str, *, lenient: bool = False, base: Any = None) -> Any:
    """`value` as type `hint`, or ConfigFieldError naming `key`."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            return value
        return from_dict(hint, value, base=base, prefix=f"{key}.", lenient=lenient)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        errors = []
        for option in options:
            try:
                return convert(value, option, key, lenient=lenient, base=base)
            except ConfigFieldError as exc:
                errors.append(exc)
        if len(options) == 1:
            raise ConfigFieldError(f'"{key}": expected {type_name(hint)}, got {_show(value)}')
        raise errors[-1]
    if origin is Literal:
        if value not in args:
            raise ConfigFieldError(f'"{key}": expected one of {list(args)}, got {_show(value)}')
        return value
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except ValueError:
            raise ConfigFieldError(f'"{key}": expected one of {[m.value for m in hint]}, '
                                   f"got {_show(value)}") from None
    if origin is tuple or hint is tuple:
        return _tuple(value, hint, args, key, lenient)
    if origin is dict or hint is dict:
        if not isinstance(value, Mapping):
            raise _bad(key, hint, value)
        return dict(value)
    if hint in (bool, int, float, str):
        return _scalar(value, hint, key, lenient)
    raise ConfigFieldError(f'"{key}": unsupported field type {hint}')  # pragma: no cover


def _tuple(value: Any, hint: Any, args: tuple, key: str, lenient: bool) -> tuple:
    if lenient and isinstance(value, (str, os.PathLike)) and args in ((str, ...),):
        return () if value == "" else (os.fspath(value),)  # one path alone is a list of one
    if lenient and value is None:
        return ()
    if not isinstance(value, (list, tuple)):
        raise _bad(key, hint, value)
    if not args:
        return tuple(value)
    if len(args) == 2 and args[1] is Ellipsis:
        if args[0] is str and not all(isinstance(v, (str, os.PathLike)) for v in value):
            raise _bad(key, hint, value)  # [1, 2] is not a list of names or paths, even leniently
        return tuple(convert(v, args[0], f"{key}[{i}]", lenient=lenient) for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigFieldError(f'"{key}": expected {len(args)} entries, got {_show(value)}')
    return tuple(convert(v, a, f"{key}[{i}]", lenient=lenient) for i, (v, a) in enumerate(zip(value, args)))


def _scalar(value: Any, hint: type, key: str, lenient: bool) -> Any:
    if hint is bool:
        if isinstance(value, bool):
            return value
        if lenient and isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise _bad(key, hint, value)
    if isinstance(value, bool):  # JSON true is not a number here
        raise _bad(key, hint, value)
    if hint is int:
        if isinstance(value, int):
            return value
        if lenient and isinstance(value, (float, str)):
            try:
                f = float(value)
            except ValueError:
                raise _bad(key, hint, value) from None
            if f == int(f):
                return int(f)
        raise _bad(key, hint, value)
    if hint is float:
        if isinstance(value, (int, float)):
            return float(value)
        if lenient and isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                raise _bad(key, hint, value) from None
        raise _bad(key, hint, value)
    if isinstance(value, str):
        return value
    if lenient and value is None:  # an empty YAML value
        return ""
    if lenient and isinstance(value, os.PathLike):
        return os.fspath(value)
    if lenient and isinstance(value, (int, float)):
        return str(value)
    raise _bad(key, hint, value)


def type_name(hint: Any) -> str:
    if isinstance(hint, type):
        return hint.__name__
    return str(hint).replace("typing.", "").replace("NoneType", "None")


def _show(value: Any) -> str:
    try:
        return json.dumps(value)
    except (TypeError, ValueError):
        return repr(value)


def _bad(key: str, hint: Any, value: Any) -> ConfigFieldError:
    return ConfigFieldError(f'"{key}": expected {type_name(hint)}, got {_show(value)}')


def require_at_least(cfg: Any, names: tuple[str, ...], minimum: int = 1) -> None:
    """For a config's ``__post_init__``: ValueError "<Class>.<name> must be >= <minimum>, got <value>"
    for the first field of `names` below `minimum`."""
    for name in names:
        value = getattr(cfg, name)
        if value < minimum:
            raise ValueError(f"{type(cfg).__name__}.{name} must be >= {minimum}, got {value}")


def read_json_object(path: str | os.PathLike, label: str) -> dict[str, Any]:
    """The JSON object in file `path` (which the caller has checked exists: its message says what
    the file is for); ValueError "<label> '<path>' is not valid JSON: ..." or "... must hold a JSON
    object" otherwise."""
    with open(path, encoding="utf-8") as f:
        text = f.read()
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{label} '{path}' is not valid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{label} '{path}' must hold a JSON object")
    return data


class DictConfig:
    """Mixin of the config dataclasses: ``cfg.to_dict()`` and ``Cls.from_dict(d, base=...)``
    through the one converter above (unknown keys and wrong types name the field)."""

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls: type[T], data: Mapping[str, Any], base: T | None = None) -> T:
        try:
            return from_dict(cls, data, base=base)
        except ConfigFieldError as exc:
            raise ConfigFieldError(f"{cls.__name__}: {exc}") from None


__all__ = ["ConfigFieldError", "DictConfig", "convert", "field_hints", "from_dict", "read_json_object",
           "require_at_least", "to_dict", "type_name"]
