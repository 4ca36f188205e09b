"""Offscreen RGB / depth rendering with one reused mujoco.Renderer, plus OpenCV-convention camera models."""
from __future__ import annotations

import mujoco
import numpy as np

from .types import CameraModel

# MuJoCo cameras look along their -z with y up; OpenCV cameras look along +z with y down.
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


class CameraRig:
    """Renders the named cameras at one size. The renderer (an OpenGL context) is made once and reused."""

    def __init__(self, model: mujoco.MjModel, camera_ids: dict[str, int], names: tuple[str, ...],
                 width: int, height: int, *, depth: bool, shadows: bool) -> None:
        missing = [n for n in names if camera_ids.get(n, -1) < 0]
        if missing:
            raise ValueError(f"model has no camera named {missing}")
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(f"image size {width}x{height} exceeds the scene's offscreen buffer "
                             f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}")
        self._model = model
        self._ids = {n: camera_ids[n] for n in names}
        self.width, self.height, self.depth = width, height, depth
        self._renderer = mujoco.Renderer(model, height=height, width=width)
        self._option = mujoco.MjvOption()
        self._shadows = shadows
        self._rgb = {n: np.empty((height, width, 3), np.uint8) for n in names}  # reused output buffers

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._ids)

    def _update(self, data: mujoco.MjData, cam: int) -> None:
        self._renderer.update_scene(data, camera=cam, scene_option=self._option)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self._shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False

    def render(self, data: mujoco.MjData) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """RGB uint8 [H, W, 3] and (if enabled) z-depth float32 [H, W] in metres for every camera."""
        images, depths = {}, {}
        for name, cam in self._ids.items():
            self._update(data, cam)
            images[name] = self._renderer.render(out=self._rgb[name]).copy()
            if self.depth:
                self._renderer.enable_depth_rendering()
                depths[name] = self._renderer.render().astype(np.float32)
                self._renderer.disable_depth_rendering()
        return images, depths

    def camera_models(self, data: mujoco.MjData) -> dict[str, CameraModel]:
        return {name: self.camera_model(data, cam) for name, cam in self._ids.items()}

    def camera_model(self, data: mujoco.MjData, cam: int) -> CameraModel:
        fovy = np.deg2rad(self._model.cam_fovy[cam])
        f = 0.5 * self.height / np.tan(0.5 * fovy)  # square pixels: MuJoCo's fovy is vertical
        # OpenCV puts pixel centres on integers, MuJoCo's image spans [0, W]: centre at (W - 1) / 2
        K = np.array([[f, 0.0, (self.width - 1) / 2.0], [0.0, f, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]])
        T = np.eye(4)
        T[:3, :3] = data.cam_xmat[cam].reshape(3, 3) @ _MJ_TO_CV
        T[:3, 3] = data.cam_xpos[cam]
        return CameraModel(K=K, width=self.width, height=self.height, T_world_cam=T)

    def close(self) -> None:
        self._renderer.close()
