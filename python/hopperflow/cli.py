"""The ``hopperflow`` command line.

Subcommands are modules that expose ``add_parser(subparsers)``; each registers its parser
and sets ``func`` (called with the parsed arguments, returning an exit code). Adding one is a
single line in ``SUBCOMMANDS``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from ._core import __version__
from .errors import HopperflowError

#: (name, module) of each subcommand, in the order ``--help`` lists them.
SUBCOMMANDS: list[tuple[str, str]] = [
    ("run", "hopperflow.run_cmd"),
    ("reproduce", "hopperflow.reproduce"),
    ("demo", "hopperflow.demo"),
    ("clog", "hopperflow.clog.command"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="hopperflow",
        description="Granular DEM of frictional spheres in hoppers.",
    )
    parser.add_argument("--version", action="version", version=f"hopperflow {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for _name, module in SUBCOMMANDS:
        importlib.import_module(module).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse ``argv`` and run the subcommand.

    Errors raised by hopperflow (and invalid values, ``ValueError``) print one line to stderr
    and exit with status 2; a file that cannot be read or written (full disk, a folder that
    cannot be made, no permission) prints one line naming the file and exits with status 1
    (checkpoints are written atomically, so those already written are intact); Ctrl-C exits
    with status 130.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (HopperflowError, ValueError) as e:
        print(f"hopperflow {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        where = f" {e.filename!s}" if e.filename else ""
        print(
            f"hopperflow {args.command}: error: cannot write or read{where}: "
            f"{e.strerror or e}. The run stopped; checkpoints already written are intact "
            "(resume with --resume once the problem is fixed).",
            file=sys.stderr,
        )
        return 1
    except KeyboardInterrupt:
        print(f"hopperflow {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
