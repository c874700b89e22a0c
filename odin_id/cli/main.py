"""Entry point of the `odin` console script."""
from __future__ import annotations

import argparse
import importlib
import sys

from odin_id import __version__

# command modules of odin_id.cli, in the order `odin --help` lists them (data flows top to bottom)
COMMANDS = ["simulate"]

_EPILOG = """\
A pool day: film a run, `odin track RUN`, `odin fuse RUN`, `odin fit RUN`, `odin replan RUN`,
run again, `odin compare RUN`. `odin demo` does all of it on the packaged example.
Run `odin COMMAND --help` for the options of each command."""


class CommandError(Exception):
    """An error a command reports as one line on stderr (exit status 2)."""


def build_parser():
    parser = argparse.ArgumentParser(
        prog="odin", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_EPILOG,
        description="ODIN AUV pool experiments: video tracking, fusion, identification, planning, "
                    "comparison and FMU export.")
    parser.add_argument("--version", action="version", version=f"odin {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"odin_id.cli.{name.replace('-', '_')}").register(sub)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"odin {args.command}: interrupted", file=sys.stderr)
        return 130
    except (CommandError, ValueError, RuntimeError, OSError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        print(f"odin {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # python -m odin_id.cli.main
    sys.exit(main())
