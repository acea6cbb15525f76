"""The ``drumflow`` command line: one module per command in :mod:`pipeline.cli`.

Each command module has ``register(sub, common)``, which adds its parser and sets ``func`` to the
function that runs it.  Bad input raises one of :data:`~pipeline.errors.USER_ERRORS`: its one line goes to
stderr and the exit status is 2, without a traceback.  SIGTERM and SIGHUP stop a command as Ctrl-C
does (a KeyboardInterrupt, so that temporary files are removed on the way out); the exit status is
128 + the signal's number: 130 for Ctrl-C (SIGINT), 143 for SIGTERM, 129 for SIGHUP.
"""
from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import signal
import sys
import threading

from pipeline.errors import USER_ERRORS

COMMANDS = ["run", "locate", "render", "demo", "solve", "porthole", "bench", "batch", "fit", "report", "inspect"]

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


STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))
"""Signals handled as SIGINT is: they raise KeyboardInterrupt in the main thread."""

_received: list[int] = []  # the stop signals received while the current command ran


def _signals_received() -> list[int]:
    """The list of stop signals received, kept in the importable module ``pipeline.cli.main`` (also
    when this file runs as ``python -m pipeline.cli.main``, whose ``__main__`` is another copy), so
    that the commands, which import it, read the same list."""
    import pipeline.cli.main as importable

    return importable._received


def _on_stop_signal(signum, frame) -> None:
    _signals_received().append(signum)
    raise KeyboardInterrupt


@contextlib.contextmanager
def stop_signals_interrupt():
    """While the block runs, SIGTERM and SIGHUP raise KeyboardInterrupt in the main thread, as
    SIGINT does, so that every command cleans up after them as after Ctrl-C (no temporary file
    left, worker processes stopped).  A signal that is ignored (SIGHUP under ``nohup``) stays
    ignored; the previous handlers are restored after.  Outside the main thread it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    for sig in STOP_SIGNALS:
        if signal.getsignal(sig) == signal.SIG_IGN:
            continue
        previous[sig] = signal.signal(sig, _on_stop_signal)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


def interrupted_status() -> int:
    """The exit status of a command stopped by a signal: 128 + its number (130 for SIGINT)."""
    received = _signals_received()
    return 128 + int(received[-1] if received else signal.SIGINT)


def interrupted_by() -> str:
    """The name of the stop signal that ended the command, in brackets (``" (SIGTERM)"``), or an
    empty string after Ctrl-C."""
    received = _signals_received()
    return f" ({signal.Signals(received[-1]).name})" if received else ""


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (None: the process's own, ``sys.argv[1:]``); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(command_of(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    setup_logging(args)
    _signals_received().clear()
    try:
        with stop_signals_interrupt():
            status = args.func(args)
    except USER_ERRORS as exc:
        print(f"drumflow {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"drumflow {args.command}: interrupted{interrupted_by()}; no partial output was left", file=sys.stderr)
        return interrupted_status()
    return int(status or 0)


def progress_enabled(args: argparse.Namespace) -> bool:
    """A progress bar only when not quiet and stderr is a terminal."""
    return not getattr(args, "quiet", 0) and sys.stderr.isatty()


if __name__ == "__main__":
    sys.exit(main())
