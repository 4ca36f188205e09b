"""Perturbed expert rollouts: recovery demonstrations (DART-style) for `mix3d collect`.

A scripted expert never misses, so its demonstrations only visit states on its own path, and a
policy that drifts a centimetre or two off that path (where the tiny policy fails its grasps) has
no example of steering back. Here the collector executes the expert's action plus, now and then,
a random kick, while the bag records the expert's own action as the label. The expert is closed
loop, so its next action steers back from wherever the kick left the arm: the data then holds
off-path states labelled with the correction (Laskey et al., "DART", CoRL 2017, inject noise into
the supervisor's rollouts for the same reason).

Kicks are sparse rather than every-step Gaussian noise because the policy plans chunks: a kick
followed by clean steps shows the whole correction, where zero-mean noise on every step mostly
averages out inside a chunk. Only where the expert says it is safe (`perturbable`) is an action
kicked, so grasps and placements stay the expert's and the episodes still succeed.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class PerturbConfig:
    """prob: chance that a perturbable step is kicked; radius: largest horizontal kick in metres
    (uniform over a disk, so small and large kicks are both common); the vertical kick is uniform
    within a third of it (descents keep their clearance). prob 0 turns perturbation off."""

    prob: float = 0.0
    radius: float = 0.03

    def __post_init__(self) -> None:
        if not 0.0 <= self.prob <= 1.0:
            raise ValueError(f"perturbation probability must be in [0, 1], got {self.prob}")
        if not 0.0 < self.radius <= 0.2:
            raise ValueError(f"perturbation radius must be in (0, 0.2] m, got {self.radius}")

    @property
    def enabled(self) -> bool:
        return self.prob > 0.0

    def as_meta(self) -> dict[str, str]:
        return {f"perturb_{k}": f"{v:g}" for k, v in asdict(self).items()}


def episode_rng(seed: int) -> np.random.Generator:
    """The kicks of the episode with this seed: the same seed gives the same kicks (a second
    stream of the seed, so the scene's own randomness is untouched)."""
    return np.random.default_rng((int(seed), 0xD4A7))


def kick(cfg: PerturbConfig, rng: np.random.Generator) -> np.ndarray:
    """[3] one position kick (m): uniform over the disk of `radius`, z within radius / 3."""
    r = cfg.radius * np.sqrt(rng.uniform())
    a = rng.uniform(0.0, 2.0 * np.pi)
    return np.array([r * np.cos(a), r * np.sin(a), rng.uniform(-1.0, 1.0) * cfg.radius / 3.0])


def executed_action(label: np.ndarray, expert, cfg: PerturbConfig, rng: np.random.Generator,
                    limits: np.ndarray | None) -> tuple[np.ndarray, bool]:
    """(the action to execute [7], whether it was kicked) for the expert's `label` [7]. The
    rotation and gripper parts are never changed; the motion stays within the env's per-step
    `limits` [6]. An expert without `perturbable` is refused: kicking it blindly could make it
    close its fingers beside the object."""
    if not cfg.enabled:
        return label, False
    if not hasattr(expert, "perturbable"):
        raise ValueError(f"{type(expert).__name__} does not say where it may be perturbed "
                         "(no `perturbable` property); collect it without --perturb-prob")
    if not expert.perturbable or rng.uniform() >= cfg.prob:
        return label, False
    out = np.array(label, dtype=float, copy=True)
    out[:3] = np.clip(out[:3] + kick(cfg, rng), -limits[:3], limits[:3])
    return out, True
