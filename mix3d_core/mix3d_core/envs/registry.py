"""Environment implementations found by name through Python entry points.

A package that provides an environment declares, in its setup.py,

    entry_points={"mix3d.environments": ["<name> = <module>:<factory>"]}

where `<factory>()` returns an `EnvironmentBackend`; sim_bridge registers the MuJoCo sim as
"mujoco". mix3d_core itself never imports an environment package.
"""
from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points

from .protocol import EnvironmentBackend

ENTRY_POINT_GROUP = "mix3d.environments"
DEFAULT_ENVIRONMENT = "mujoco"


class EnvironmentNotFound(ValueError):
    """No installed package registers the requested environment (a bad input, not a bug)."""


def available_environments() -> dict[str, EntryPoint]:
    """Environment name -> its entry point, for every installed package that registers one."""
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def load_environment(name: str = DEFAULT_ENVIRONMENT) -> EnvironmentBackend:
    """The backend registered as `name`; EnvironmentNotFound says what is installed and what to do."""
    found = available_environments()
    if name not in found:
        have = ", ".join(sorted(found)) or "none"
        raise EnvironmentNotFound(
            f"no environment named {name!r} is installed (entry-point group {ENTRY_POINT_GROUP!r} "
            f"has: {have}); the MuJoCo sim registers {DEFAULT_ENVIRONMENT!r}: install it with "
            "`pip install -e sim_bridge` (scripts/bootstrap.sh does)")
    backend = found[name].load()()
    if not isinstance(backend, EnvironmentBackend):
        raise TypeError(f"entry point {found[name].value!r} ({ENTRY_POINT_GROUP}:{name}) returned "
                        f"{type(backend).__name__}, which lacks the EnvironmentBackend methods")
    return backend
