"""CameraRig's object segmentation: labels land on the right object and map to the OBJECTS order."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sim_bridge.cameras import OBJECT_LABELS, CameraRig, object_geom_labels
from sim_bridge.objects import OBJECTS
from sim_bridge.tasks import TASKS


def _project(cam, point: np.ndarray) -> tuple[np.ndarray, float]:
    T = cam.T_world_cam
    p = T[:3, :3].T @ (point - T[:3, 3])
    uv = (cam.K @ p)[:2] / p[2]
    return uv, p[2]


def test_every_object_geom_gets_its_objects_label(physics_env):
    model = physics_env.model
    lut = object_geom_labels(model)
    assert lut.shape == (model.ngeom + 1,) and lut[-1] == 0  # pixels without a geom (id -1)
    for i, name in enumerate(OBJECT_LABELS):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        geoms = np.flatnonzero(model.geom_bodyid == body)
        assert len(geoms) == len(OBJECTS[name].geoms)
        assert (lut[geoms] == i + 1).all()
    assert int((lut[:-1] > 0).sum()) == sum(len(o.geoms) for o in OBJECTS.values())  # robot, table: 0


@pytest.mark.parametrize("task", sorted(TASKS))
def test_the_pixel_at_an_objects_projected_centre_carries_its_label(physics_env, task):
    env = physics_env
    env.reset(task, seed=3)
    size = 160
    rig = CameraRig(env.model, env.index.camera_ids, ("primary", "wrist"), size, size, depth=True,
                    shadows=False, segmentation=True)
    try:
        seg = rig.render_segmentation(env.data)
        _, depth = rig.render(env.data)
        cams = rig.camera_models(env.data)
    finally:
        rig.close()
    checked = {"primary": 0, "wrist": 0}
    for view in ("primary", "wrist"):
        labels = seg[view]
        assert labels.shape == (size, size) and labels.dtype == np.uint8
        assert labels.max() <= len(OBJECT_LABELS) and (labels == 0).any()  # table / robot stay 0
        for name in env.active_objects:
            label = OBJECT_LABELS.index(name) + 1
            uv, z = _project(cams[view], env.object_position(name))
            u, v = np.round(uv).astype(int)
            if z <= 0 or not (0 <= u < size and 0 <= v < size):
                continue
            if depth[view][v, u] < z - OBJECTS[name].footprint:
                continue  # something nearer than any part of the object: the gripper hides it
            # the basket's body origin is on its floor and the spoon's on its thin handle: a
            # one-pixel neighbourhood absorbs rounding at their edges
            patch = labels[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2]
            assert (patch == label).any(), f"{task}/{view}: no {name} label at its centre {uv}"
            checked[view] += 1
    assert checked["primary"] >= len(env.active_objects) - 1, "the primary view sees the table's objects"


def test_segmentation_needs_the_flag(physics_env):
    env = physics_env
    rig = CameraRig(env.model, env.index.camera_ids, ("primary",), 32, 32, depth=False, shadows=False)
    try:
        assert not rig.segmentation
        with pytest.raises(RuntimeError, match="segmentation=True"):
            rig.render_segmentation(env.data)
    finally:
        rig.close()
