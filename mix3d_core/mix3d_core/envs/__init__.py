"""Environments as the core sees them: structural protocols plus a registry of implementations."""
from .protocol import Environment, EnvironmentBackend, Expert, Observation, SceneEnvironment, SceneRenderer, StepOutcome
from .registry import (
    DEFAULT_ENVIRONMENT,
    ENTRY_POINT_GROUP,
    EnvironmentNotFound,
    available_environments,
    load_environment,
)

__all__ = [
    "DEFAULT_ENVIRONMENT", "ENTRY_POINT_GROUP", "Environment", "EnvironmentBackend", "EnvironmentNotFound",
    "Expert", "Observation", "SceneEnvironment", "SceneRenderer", "StepOutcome", "available_environments",
    "load_environment",
]
