"""The ``drumflow`` command line: one module per command in :mod:`pipeline.cli`.

Each command module has ``register(sub, common)``, which adds its parser and sets ``func`` to the
function that runs it.  Bad input raises one of :data:`~pipeline.errors.USER_ERRORS`: its one line goes to
stderr and the exit status is 2, without a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

from pipeline.errors import USER_ERRORS

COMMANDS = ["run", "locate", "render", "demo", "solve", "porthole", "bench", "batch", "fit", "report"]

log = logging.getLogger("drumflow")


def command_of(argv: list[str]) -> str | None:
    """The command named in ``argv`` (its first word that is not an option), or None."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def package_version() -> str:
    """The installed package's version (``importlib.metadata``), or "unknown" outside an install."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("drumflow")
    except PackageNotFoundError:
        return "unknown"


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser with every command, or with command ``only`` alone (importing one module is faster)."""
    parser = argparse.ArgumentParser(
        prog="drumflow",
        description="Fast-camera analysis and Saint-Venant modelling of granular surface flows in a rotating drum.")
    parser.add_argument("--version", action="version", version=f"drumflow {package_version()}")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-q", "--quiet", action="count", default=0, help="print less (no progress bar)")
    common.add_argument("-v", "--verbose", action="count", default=0, help="print more")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in [only] if only else COMMANDS:
        try:
            module = importlib.import_module(f"pipeline.cli.{name}_command")
        except ModuleNotFoundError as exc:
            if exc.name == f"pipeline.cli.{name}_command":
                continue
            raise
        module.register(sub, common)
    return parser


def setup_logging(args: argparse.Namespace) -> None:
    level = logging.INFO + 10 * (getattr(args, "quiet", 0) - getattr(args, "verbose", 0))
    logging.basicConfig(level=max(level, logging.DEBUG), format="%(message)s", stream=sys.stderr)
    log.setLevel(max(level, logging.DEBUG))


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (None: the process's own, ``sys.argv[1:]``); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(command_of(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    setup_logging(args)
    try:
        status = args.func(args)
    except USER_ERRORS as exc:
        print(f"drumflow {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"drumflow {args.command}: interrupted; no partial output was left", file=sys.stderr)
        return 130
    return int(status or 0)


def progress_enabled(args: argparse.Namespace) -> bool:
    """A progress bar only when not quiet and stderr is a terminal."""
    return not getattr(args, "quiet", 0) and sys.stderr.isatty()


if __name__ == "__main__":
    sys.exit(main())
