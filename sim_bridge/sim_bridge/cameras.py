"""Offscreen RGB / depth (and optional object segmentation) rendering with one reused
mujoco.Renderer, plus OpenCV-convention camera models.

Segmentation labels are object indices, not MuJoCo ids: pixel value i + 1 is object
`OBJECT_LABELS[i]` (the `objects.OBJECTS` order), 0 is anything else (table, robot, background).
Objects are the free bodies `<name>` that `objects.add_objects` builds, so every geom of that
body (`<name>/g<k>`) gets the object's label.
"""
from __future__ import annotations

import mujoco
import numpy as np

from .objects import OBJECTS
from .types import CameraModel

OBJECT_LABELS: tuple[str, ...] = tuple(OBJECTS)

# MuJoCo cameras look along their -z with y up; OpenCV cameras look along +z with y down.
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


def object_geom_labels(model: mujoco.MjModel, names: tuple[str, ...] = OBJECT_LABELS) -> np.ndarray:
    """uint8 [ngeom + 1]: label of every geom (i + 1 for the geoms of body `names[i]`, else 0);
    the extra last entry is what pixels without a geom (MuJoCo id -1) index."""
    if len(names) > 254:
        raise ValueError(f"at most 254 object labels fit a uint8 segmentation, got {len(names)}")
    lut = np.zeros(model.ngeom + 1, np.uint8)
    for i, name in enumerate(names):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if body < 0:
            raise ValueError(f"model has no object body named {name!r}")
        lut[:-1][model.geom_bodyid == body] = i + 1
    return lut


class CameraRig:
    """Renders the named cameras at one size. The renderer (an OpenGL context) is made once and reused.

    `segmentation=True` enables `render_segmentation` (an extra render pass per camera, so it is off
    unless asked for: only geometry pretraining needs it)."""

    def __init__(self, model: mujoco.MjModel, camera_ids: dict[str, int], names: tuple[str, ...],
                 width: int, height: int, *, depth: bool, shadows: bool, segmentation: bool = False) -> None:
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
        self._labels = object_geom_labels(model) if segmentation else None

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

    @property
    def segmentation(self) -> bool:
        return self._labels is not None

    def render_segmentation(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """Object labels uint8 [H, W] per camera (module doc), from MuJoCo's segmentation render."""
        if self._labels is None:
            raise RuntimeError("CameraRig was built without segmentation=True")
        out = {}
        for name, cam in self._ids.items():
            self._update(data, cam)
            self._renderer.enable_segmentation_rendering()
            try:
                seg = self._renderer.render()  # [H, W, 2] int32: (object id, object type); -1 = none
            finally:
                self._renderer.disable_segmentation_rendering()
            ids = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
            out[name] = self._labels[ids]  # id -1 reads the LUT's last entry, 0
        return out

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
