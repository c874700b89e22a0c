"""Entry point of the `odin` console script."""

from __future__ import annotations

import argparse
import atexit
import contextlib
import gc
import importlib
import os
import pkgutil
import signal
import sys
import threading

import odin_id.cli

# `odin --help` lists the commands in this order (the order of a pool day); any other command module
# of odin_id.cli (a module with register(subparsers)) follows alphabetically.
ORDER = [
    "demo",
    "synth",
    "excite",
    "lens",
    "calibrate",
    "track",
    "fuse",
    "fit",
    "plan",
    "replan",
    "simulate",
    "compare",
    "report",
    "day",
    "export_fmu",
    "check_fmu",
    "bench",
]


def command_modules():
    """Names of the command modules in odin_id.cli, in help order."""
    found = {
        m.name
        for m in pkgutil.iter_modules(odin_id.cli.__path__)
        if m.name != "main" and not m.name.startswith("_")
    }
    return [n for n in ORDER if n in found] + sorted(found - set(ORDER))


_EPILOG = """\
A pool day: film a board once per camera, `odin lens board.mp4 --board ...`; film a run,
`odin calibrate RUN`, `odin track RUN`, `odin fuse RUN`, `odin fit RUN`, `odin replan RUN`,
run again, `odin compare RUN`; `odin day DAY_DIR` runs every stage of every run of a day (on Dask).
`odin demo` does all of it on the packaged example.
Run `odin COMMAND --help` for the options of each command."""


class CommandError(Exception):
    """An error a command reports as one line on stderr (exit status 2)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C's KeyboardInterrupt: the same clean-up runs (temporary
    files removed, forked workers stopped, previous outputs kept); the command exits 143 (128 + 15)."""


_COMMAND_PID = None
"""The process whose SIGTERM is turned into :class:`Terminated` (set by :func:`_sigterm_as_interrupt`)."""


def _on_sigterm(signum, frame):
    if os.getpid() != _COMMAND_PID:
        # a forked worker (a multiprocessing pool's, stopped by its pool with SIGTERM) inherits the handler:
        # it dies as SIGTERM's default would, without a traceback
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGTERM)
        return
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # one clean-up: a second SIGTERM does not interrupt it
    raise Terminated()


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """Handle SIGTERM like SIGINT for the block (main thread only; elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    global _COMMAND_PID
    _COMMAND_PID = os.getpid()
    old = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


class _VersionAction(argparse.Action):
    """`odin --version`: the package version, looked up only when asked for (importlib.metadata is slow)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(
            option_strings, dest=dest, default=default, nargs=0, help=help or "show the version and exit"
        )

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"odin {odin_id.__version__}")
        parser.exit()


def _stop_forked_parts():
    """Stop the forked workers a command left running (an interrupted one's); none if it made none."""
    parallel = sys.modules.get("odin_id.parallel")
    if parallel is not None:
        parallel.stop_all()


def build_parser(only=None):
    """The `odin` parser with every command, or with only the command module `only` (faster start-up:
    some commands' parsers import their library module to list its options)."""
    parser = argparse.ArgumentParser(
        prog="odin",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_EPILOG,
        description="ODIN AUV pool experiments: video tracking, fusion, identification, planning, "
        "comparison and FMU export.",
    )
    parser.add_argument("--version", action=_VersionAction)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in [only] if only else command_modules():
        importlib.import_module(f"odin_id.cli.{name}").register(sub)
    return parser


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    first = argv[0].replace("-", "_") if argv and not argv[0].startswith("-") else None
    parser = build_parser(only=first if first in command_modules() else None)
    args = parser.parse_args(argv)
    # at exit, skip the collector's last passes over every object (pandas makes many, in the commands
    # that import it); atexit handlers, flushing and refcount frees still happen
    atexit.unregister(gc.freeze)  # (once, however often main() is called in one process)
    atexit.register(gc.freeze)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        with _sigterm_as_interrupt():
            try:
                return int(args.func(args) or 0)
            finally:
                _stop_forked_parts()
    except Terminated:
        print(f"odin {args.command}: terminated (SIGTERM); unfinished outputs removed", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"odin {args.command}: interrupted", file=sys.stderr)
        return 130
    except (CommandError, ValueError, RuntimeError, OSError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        print(f"odin {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # python -m odin_id.cli.main
    sys.exit(main())
