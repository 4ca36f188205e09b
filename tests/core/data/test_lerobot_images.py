"""Issue 21 defect 2: a LeRobot dataset stored with image features (use_videos=False) imports with
both cameras (built here with LeRobot's conventions: PNG bytes in an HF Image struct column)."""
from __future__ import annotations

import io
import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from mix3d_core.data import BagDataset, DatasetConfig, synthetic
from mix3d_core.data.lerobot import export_lerobot, import_lerobot

HW = (24, 32)


def _png(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")
    return buf.getvalue()


def test_image_features_import_with_both_cameras(tmp_path):
    synthetic.write_episode(tmp_path / "bags", "ep_a", steps=3, hw=HW)
    export_lerobot(tmp_path / "bags", tmp_path / "lr")
    root = tmp_path / "lr"
    info = json.loads((root / "meta/info.json").read_text())
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    img_t = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    for v, cam in enumerate(("primary", "wrist")):
        key = f"observation.images.{cam}"
        cells = [{"bytes": _png(synthetic.frame(t, v, HW)), "path": f"frame_{t:06d}.png"} for t in range(3)]
        data = data.append_column(key, pa.array(cells, img_t))
        info["features"][key] = {"dtype": "image", "shape": [*HW, 3], "names": ["height", "width", "channels"]}
    pq.write_table(data, root / "data/chunk-000/file-000.parquet")
    (root / "meta/info.json").write_text(json.dumps(info))
    for p in (root / "videos").rglob("*.mp4"):
        p.unlink()
    import_lerobot(root, tmp_path / "back")
    ds = BagDataset(tmp_path / "back", DatasetConfig(image_size=HW, chunk_len=1, cache_index=False))
    assert len(ds) == 3 and not ds.skipped
    for v in range(2):
        np.testing.assert_array_equal(ds.frame(0, v, 2, resize=False), synthetic.frame(2, v, HW))
