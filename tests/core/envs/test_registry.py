"""The environment registry: names come from the `mix3d.environments` entry-point group."""
from __future__ import annotations

from importlib.metadata import EntryPoint

import pytest

from mix3d_core.envs import registry
from mix3d_core.envs.registry import EnvironmentNotFound, load_environment


def _fake_group(monkeypatch, **targets):
    eps = [EntryPoint(name, value, registry.ENTRY_POINT_GROUP) for name, value in targets.items()]
    monkeypatch.setattr(registry, "entry_points", lambda group: [e for e in eps if e.group == group])


class _Backend:
    name = "fake"

    def tasks(self):
        return {"t": "do t"}

    def make(self, **kw):
        return kw


def test_unknown_name_says_what_is_installed_and_how_to_get_the_sim(monkeypatch):
    _fake_group(monkeypatch)
    with pytest.raises(EnvironmentNotFound, match=r"no environment named 'mujoco'.*has: none.*pip install -e sim_bridge"):
        load_environment()
    assert issubclass(EnvironmentNotFound, ValueError)  # the CLI reports it as bad input (exit 2)


def test_a_registered_factory_is_called_and_checked(monkeypatch):
    _fake_group(monkeypatch, fake=f"{__name__}:_Backend", bad="builtins:dict")
    backend = load_environment("fake")
    assert backend.tasks() == {"t": "do t"} and backend.make(max_steps=3) == {"max_steps": 3}
    with pytest.raises(TypeError, match="lacks the EnvironmentBackend methods"):
        load_environment("bad")
    with pytest.raises(EnvironmentNotFound, match="has: bad, fake"):
        load_environment("other")
