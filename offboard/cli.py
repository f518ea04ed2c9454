"""`offboard` command line: dispatches to the modules in `offboard.commands`."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from offboard import __version__
from offboard.errors import OffboardError

#: Subcommand modules, in the order `--help` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "check",
    "run",
    "upload",
    "sim",
    "fleet",
    "campaign",
    "tune",
    "bench",
    "faults",
    "compile",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="offboard",
        description=(
            "MAVLink offboard controller for PX4-style quadrotors: continuous constrained "
            "predictive position control with no-fly zones. Units are SI (m, s, rad unless a "
            "flag says deg); mission coordinates are local ENU or NED as the file says."
        ),
    )
    parser.add_argument("--version", action="version", version=f"offboard {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"offboard.commands.{name}").add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except OffboardError as exc:
        print(f"offboard {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print(f"offboard {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
