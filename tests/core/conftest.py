"""Fixtures shared by the core (ROS-free) tests."""
from __future__ import annotations

import pytest
import torch


@pytest.fixture
def one_thread():
    """torch on one thread for the test: CPU results are then reproducible on any core count."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def tiny_vggt_dir():
    """Factory: a random-init tiny VGGT (or `model`) saved in `tmp / "vggt"`, with (by default) a random object
    head and an object lift fitted to a made-up camera map, as `mix3d pretrain-geometry` leaves them."""
    import numpy as np

    from mix3d_core.models.vggt import VGGT, save_vggt
    from mix3d_core.models.vggt.object_head import ObjectHead, save_object_head
    from mix3d_core.models.vggt.object_lift import lift_from_fit, save_object_lift
    from mix3d_core.models.vggt.vggt import VGGTConfig

    def make(tmp, with_head: bool = True, objects: int = 8, model: VGGT | None = None):
        model = VGGT(VGGTConfig.tiny()) if model is None else model
        cfg = model.config
        d = tmp / "vggt"
        save_vggt(model, d)
        if with_head:
            names = [f"obj{i}" for i in range(objects)]
            save_object_head(ObjectHead(cfg.feature_dim, objects), d, names, cfg.patch_size, 1.0)
            uv = np.random.default_rng(0).uniform(0, 1, (40, objects, 2))
            world = np.concatenate([uv * 0.5, np.full((40, objects, 1), 0.02)], -1)
            save_object_lift(lift_from_fit(uv, world, np.ones((40, objects), bool)), d, names)
        return d

    return make
