"""`deform-sim bag info|repair|resim`: the bag commands of the headless CLI.

`register(subparsers)` adds a `bag` command (with `info`, `repair`, `resim` below it) to an
argparse subparsers object; each leaf sets `func`, called as `sys.exit(args.func(args))`.
`main()` runs the same commands without the `bag` level:
`python -m deform_sim_ros.bag.cli info BAG`. Bag errors print one line and exit 2.
"""
import argparse
import sys

from .errors import BagError

EXIT_BAG_ERROR = 2
EXIT_CORRUPT = 1     # bag info: the bag reads, but chunks fail their CRC (named on stdout)


def _fail(prog: str, exc: Exception) -> int:
    print(f"{prog}: error: {exc}", file=sys.stderr)
    return EXIT_BAG_ERROR


def cmd_info(args) -> int:
    from .info import format_info
    from .reader import BagReader

    try:
        reader = BagReader(args.bag)
        bad = [] if args.quick else reader.verify()
        text = format_info(reader, bad)
    except BagError as exc:
        return _fail("bag info", exc)
    sys.stdout.write(text)
    if bad:
        print(f"error: {len(bad)} corrupt chunk(s) in {args.bag} (listed under Corrupt:); "
              f"`deform-sim bag repair {args.bag}` keeps every chunk whose CRC is good", file=sys.stderr)
        return EXIT_CORRUPT
    if reader.truncated:
        print(f"warning: {', '.join(str(f) for f in reader.truncated)} truncated (recorder did not "
              f"close it); the counts are the messages its complete chunks hold. "
              f"Run `deform-sim bag repair {args.bag}`.", file=sys.stderr)
    elif not reader.has_metadata_yaml and reader.bag_dir is not None:
        print(f"warning: {args.bag} has no metadata.yaml; run `deform-sim bag repair {args.bag}`.",
              file=sys.stderr)
    return 0


def cmd_repair(args) -> int:
    from .repair import repair

    try:
        report = repair(args.bag, keep_original=args.keep_original)
    except BagError as exc:
        return _fail("bag repair", exc)
    print(report.summary())
    return 0


def cmd_resim(args) -> int:
    from . import resim

    try:
        result = resim.resimulate(args.bag, scene=args.scene, tolerance=args.tolerance,
                                  namespace=args.namespace)
    except BagError as exc:
        return _fail("bag resim", exc)
    except resim.ResimError as exc:
        return _fail("bag resim", exc)
    print(result.report())
    return 0 if result.ok else 1


def add_bag_commands(sub) -> None:
    """Add info, repair and resim parsers to `sub` (an argparse subparsers object)."""
    p = sub.add_parser("info", help="topics, types, counts and duration of a bag (as ros2 bag info)")
    p.add_argument("bag", help="bag directory (or .mcap file)")
    p.add_argument("--quick", action="store_true",
                   help="skip the check of every chunk (decompression and CRC); counts only")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("repair", help="recover a bag whose recorder was killed; rewrite metadata.yaml")
    p.add_argument("bag", help="bag directory")
    p.add_argument("--keep-original", action="store_true",
                   help="keep a truncated file as <name>.mcap.truncated")
    p.set_defaults(func=cmd_repair)

    p = sub.add_parser("resim", help="re-simulate recorded probe poses and compare the wrench")
    p.add_argument("bag", help="bag directory")
    p.add_argument("--scene", default=None,
                   help="scene name or YAML path (default: the scene recorded in the bag on "
                        "deformable/scene, else metadata.yaml's custom_data scene; with neither: refused)")
    p.add_argument("--namespace", default=None,
                   help="namespace of the session's topics (default: the one under which the bag has "
                        "probe/wrench)")
    p.add_argument("--tolerance", type=float, default=1e-9,
                   help="largest allowed wrench difference, N (default 1e-9)")
    p.set_defaults(func=cmd_resim)


def register(subparsers) -> argparse.ArgumentParser:
    """Add `bag {info,repair,resim}` to the CLI's subparsers; returns the `bag` parser."""
    bag = subparsers.add_parser("bag", help="inspect, repair and re-simulate recorded sessions")
    sub = bag.add_subparsers(dest="bag_command", metavar="{info,repair,resim}")
    sub.required = True
    add_bag_commands(sub)
    return bag


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deform_sim_ros.bag.cli",
                                     description="rosbag2 (MCAP) bag tools")
    sub = parser.add_subparsers(dest="bag_command", metavar="{info,repair,resim}")
    sub.required = True
    add_bag_commands(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
