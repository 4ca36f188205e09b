"""`mix3d import-lerobot DIR OUT`: LeRobotDataset v3.x directory -> one bag per episode."""
from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("import-lerobot", help="convert a LeRobotDataset v3 directory to episode bags",
                       description="Cameras are the dataset's image and video features (either storage). "
                                   "A feature with no place in a bag (e.g. next.reward) is an error that "
                                   "lists the features found, unless --skip-unknown. The robot (joints, "
                                   "action space, cameras, rate) is built from the features and recorded "
                                   "in every bag; a failed import leaves no bag.")
    p.add_argument("dir", help="LeRobotDataset root (with meta/info.json)")
    p.add_argument("out", help="folder to write bag directories into")
    p.add_argument("--camera-map", action="append", default=[], metavar="NAME=OURS",
                   help="record camera NAME (short name like 'top' or the key 'observation.images.top') "
                        "as /camera/OURS/image_raw; repeatable. Unmapped cameras keep their short name")
    p.add_argument("--skip-unknown", action="store_true",
                   help="import without the features that have no place in a bag (listed on stderr)")
    p.set_defaults(func=run)


def parse_camera_map(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        name, sep, ours = item.partition("=")
        if not sep or not name.strip() or not ours.strip():
            raise ValueError(f"--camera-map expects NAME=OURS, got {item!r}")
        out[name.strip()] = ours.strip()
    return out


def run(args) -> int:
    from mix3d_core.data.lerobot import import_lerobot

    # ValueError (not a dataset, an unknown feature, a bad map) -> one line, exit status 2 (cli/main.py)
    bags = import_lerobot(args.dir, args.out, camera_map=parse_camera_map(args.camera_map),
                          skip_unknown=args.skip_unknown)
    print(f"wrote {len(bags)} bags to {args.out}")
    return 0
