"""`mix3d import-lerobot DIR OUT`: LeRobotDataset v3.x directory -> one bag per episode."""
from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("import-lerobot", help="convert a LeRobotDataset v3 directory to episode bags")
    p.add_argument("dir", help="LeRobotDataset root (with meta/info.json)")
    p.add_argument("out", help="folder to write bag directories into")
    p.set_defaults(func=run)


def run(args) -> int:
    from mix3d_core.data.lerobot import import_lerobot

    bags = import_lerobot(args.dir, args.out)
    print(f"wrote {len(bags)} bags to {args.out}")
    return 0
