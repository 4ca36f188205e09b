"""Frozen, validated configuration of the simulated robot, its cameras, control and episodes."""
from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from mix3d_core.robot.safety import SafetyLimits

ASSETS_DIR = Path(__file__).resolve().parent / "assets"
DEFAULT_ROBOT_XML = ASSETS_DIR / "wx250s_like.xml"
DEFAULT_SCENE_XML = ASSETS_DIR / "scene.xml"
CONTROL_MODES = ("ee_delta", "joint_pos")
_SAFE = SafetyLimits()  # the workspace box is the safety layer's (one number, SAFETY_PARAMS)
CAMERA_NAMES = ("primary", "wrist")


@dataclass(frozen=True)
class SimConfig:
    """Everything SimEnv needs. `robot_xml` swaps the robot for any MJCF with wx250s joint names.

    The IK target is the site `ee_site`; a robot model without it gets one on the body named
    `ee_body` (exact or as a `prefix/ee_body` suffix) at `ee_offset` in that body's frame.
    """

    robot_xml: str = str(DEFAULT_ROBOT_XML)
    scene_xml: str = str(DEFAULT_SCENE_XML)
    ee_site: str = "gripper_site"
    ee_body: str = "gripper_link"
    ee_offset: tuple[float, float, float] = (0.105, 0.0, 0.0)
    # cameras
    image_width: int = 224
    image_height: int = 224
    cameras: tuple[str, ...] = CAMERA_NAMES
    render: bool = True
    render_depth: bool = True
    shadows: bool = False
    # control
    control_mode: str = "ee_delta"
    control_hz: float = 5.0
    physics_dt: float = 0.004  # 50 physics steps per 5 Hz control step; grasps stay stable
    interp_fraction: float = 0.6  # share of a control period spent ramping joint targets
    max_delta_pos: float = 0.05  # m per control step, per axis
    max_delta_rot: float = 0.3  # rad per control step, per axis
    # the box every end-effector target is clamped into, robot base frame; sim_node passes its
    # safety parameters here, so the box it clamps with and the env's are the same numbers
    workspace_min: tuple[float, float, float] = _SAFE.workspace_min
    workspace_max: tuple[float, float, float] = _SAFE.workspace_max
    home_ee_pos: tuple[float, float, float] = (0.22, 0.0, 0.16)
    ik_damping: float = 0.02
    ik_iterations: int = 40
    # episodes
    default_task: str = "carrot_on_plate"
    max_steps: int = 60
    success_hold_steps: int = 2
    terminate_on_success: bool = True
    num_distractors: int = 3
    settle_steps: int = 100  # physics steps after placing objects, before the first observation

    def __post_init__(self) -> None:
        for name in ("robot_xml", "scene_xml"):
            if not Path(getattr(self, name)).is_file():
                raise FileNotFoundError(f"SimConfig.{name}: no MJCF file at {getattr(self, name)!r}")
        if self.image_width <= 0 or self.image_height <= 0:
            raise ValueError(f"SimConfig image size must be positive, got {self.image_width}x{self.image_height}")
        unknown = [c for c in self.cameras if c not in CAMERA_NAMES]
        if unknown or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"SimConfig.cameras must be distinct names from {CAMERA_NAMES}, got {self.cameras}")
        if self.control_mode not in CONTROL_MODES:
            raise ValueError(f"SimConfig.control_mode must be one of {CONTROL_MODES}, got {self.control_mode!r}")
        if self.control_hz <= 0 or self.physics_dt <= 0:
            raise ValueError("SimConfig.control_hz and physics_dt must be positive")
        ratio = 1.0 / (self.control_hz * self.physics_dt)
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(f"SimConfig: control period 1/{self.control_hz} s must be a whole number of "
                             f"physics steps of {self.physics_dt} s")
        if not 0.0 < self.interp_fraction <= 1.0:
            raise ValueError(f"SimConfig.interp_fraction must be in (0, 1], got {self.interp_fraction}")
        if self.max_delta_pos <= 0 or self.max_delta_rot <= 0:
            raise ValueError("SimConfig.max_delta_pos and max_delta_rot must be positive")
        if any(lo >= hi for lo, hi in zip(self.workspace_min, self.workspace_max)):
            raise ValueError(f"SimConfig workspace_min {self.workspace_min} must be below workspace_max "
                             f"{self.workspace_max} on every axis")
        if self.max_steps <= 0 or self.success_hold_steps <= 0 or self.num_distractors < 0:
            raise ValueError("SimConfig.max_steps, success_hold_steps must be positive, num_distractors >= 0")
        if self.ik_iterations <= 0 or self.ik_damping <= 0:
            raise ValueError("SimConfig.ik_iterations and ik_damping must be positive")

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return int(round(1.0 / (self.control_hz * self.physics_dt)))

    @property
    def control_dt(self) -> float:
        return 1.0 / self.control_hz

    def with_(self, **changes) -> "SimConfig":
        return replace(self, **changes)

    @classmethod
    def preset(cls, name: str, **overrides) -> "SimConfig":
        """`full`: 224 px RGB-D from both cameras; `tiny`: 64 px RGB, for CPU tests and fast rollouts."""
        presets = {
            "full": {},
            "tiny": {"image_width": 64, "image_height": 64, "render_depth": False},
        }
        if name not in presets:
            raise ValueError(f"unknown SimConfig preset {name!r}; choose from {sorted(presets)}")
        return cls(**{**presets[name], **overrides})
