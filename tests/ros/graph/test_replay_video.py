"""`mix3d replay BAG --video OUT.mp4` renders any bag (no ROS graph needed) and says where; a path
that is not a bag is one line and exit status 2."""
from __future__ import annotations

import subprocess
import sys

from mix3d_core.data import synthetic
from mix3d_core.data.video import read_video

CLI = [sys.executable, "-m", "mix3d_core.cli.main", "replay"]


def test_replay_video_writes_a_decodable_mp4(tmp_path):
    bag = synthetic.write_episode(tmp_path / "bags", "ep", steps=5, hw=(32, 40))
    out = tmp_path / "v" / "ep.mp4"
    proc = subprocess.run([*CLI, str(bag), "--video", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {out} (5 frames)" in proc.stdout
    assert sum(1 for _ in read_video(out)) == 5


def test_replay_video_of_a_non_bag_is_one_line(tmp_path):
    proc = subprocess.run([*CLI, str(tmp_path / "nope"), "--video", str(tmp_path / "x.mp4")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "nope" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "x.mp4").exists()
