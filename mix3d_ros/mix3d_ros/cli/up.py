"""`mix3d up <profile>`: run a profile's nodes (pip installs; ROS installs can use ros2 launch)."""
from __future__ import annotations

import sys


def register(sub) -> None:
    p = sub.add_parser("up", help="start a profile's ROS processes (sim, cameras, policy nodes); Ctrl-C stops all")
    p.add_argument("profile", nargs="?", help="profile name (config/<name>.yaml) or a YAML path")
    p.add_argument("--checkpoint", help="policy checkpoint directory for every node with a 'checkpoint' "
                                        "parameter (default: the profile's, else the shipped "
                                        "checkpoints/mix3d_tiny_gated)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE.PARAM=VALUE",
                   help="override one node parameter (value parsed as YAML); repeatable")
    p.add_argument("--list", action="store_true", help="list the available profiles")
    p.add_argument("--dry-run", action="store_true", help="print the commands (parameters inline) instead of "
                                                          "running them; writes nothing")
    p.add_argument("--log-dir", help="write each process's output to <log-dir>/<name>.log")
    p.add_argument("--cores", type=int, default=None,
                   help="cores the CPU budget shares among the torch stages (default: the profile's "
                        "'cores', else this machine's usable cores); a node's 'threads' set with --set wins")
    p.add_argument("--no-standby", action="store_true",
                   help="no warm standby: a respawned torch stage starts a fresh process (imports torch "
                        "and transformers again, ~10 s more here) instead of taking over a spare that "
                        "already did (~400 MB of RAM while the graph runs)")
    p.set_defaults(func=run)


def run(args) -> int:
    import shlex

    from mix3d_ros.graph.launcher import Launcher, list_profiles, load_profile

    if args.list or not args.profile:
        for name in list_profiles():
            print(f"{name}: {load_profile(name).description}")
        return 0 if args.list else 2
    try:
        profile = load_profile(args.profile, args.checkpoint, args.overrides, cores=args.cores)
    except (FileNotFoundError, ValueError) as exc:
        print(f"mix3d up: {exc}", file=sys.stderr)
        return 2
    launcher = Launcher(profile, log_dir=args.log_dir, standby=False if args.no_standby else None)
    if args.dry_run:
        print(profile.budget_line())
        for name, cmd in launcher.commands(inline=True).items():
            print(f"{name}: {shlex.join(cmd)}")
        return 0
    return launcher.run()


def main(argv: list[str] | None = None) -> int:
    """`python -m mix3d_ros.cli.up PROFILE ...` (the same as `mix3d up PROFILE ...`)."""
    import argparse
    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(prog="mix3d")
    register(parser.add_subparsers(dest="verb", required=True))
    args = parser.parse_args(["up", *(argv if argv is not None else sys.argv[1:])])
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
