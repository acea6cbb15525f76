"""The ``drumflow`` command line: one module per command in :mod:`pipeline.cli`.

Each command module has ``register(subparsers)``, which adds its parser and sets ``func`` to the
function that runs it.  Bad input raises :class:`~pipeline.errors.InputError`: its one line goes to
stderr and the exit status is 2, without a traceback.
"""
from __future__ import annotations

import os

# Our linear algebra is small; multithreaded BLAS only fights the decode thread and other processes.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import gc
import importlib
import logging
import sys

from pipeline.errors import InputError

COMMANDS = ["run", "locate", "render", "demo", "solve", "porthole", "bench", "batch", "fit", "report"]

log = logging.getLogger("drumflow")


def command_of(argv: list[str]) -> str | None:
    """The command named in ``argv`` (its first word that is not an option), or None."""
    for word in argv:
        if not word.startswith("-"):
            return word if word in COMMANDS else None
    return None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser with every command, or with command ``only`` alone (importing one module is faster)."""
    parser = argparse.ArgumentParser(
        prog="drumflow",
        description="Fast-camera analysis and Saint-Venant modelling of granular surface flows in a rotating drum.")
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


# Commands whose process may end without the interpreter's teardown once they have returned: their
# output is complete (files closed and renamed, threads stopped), and unloading numba, LLVM and scipy
# would only add ~0.2-0.3 s to every run.
FAST_EXIT = {"run"}


# Commands that start with the garbage collector off: a run's imports make long-lived objects, and
# collecting among them is work for nothing.  Where numba's JIT loads the kernels they are ~1e6 and
# the collections cost ~0.1 s; with the kernels compiled ahead of time (pipeline.aot) ~75 000, and
# the gain is within the noise.  :func:`pipeline.run.scene_runner.settle_start_up` freezes them and turns
# the collector back on.
QUIET_START = {"run"}


def reuse_freed_memory() -> None:
    """Ask glibc's allocator (where there is one) to serve blocks below 16 MB from its heap and to
    keep up to 256 MB of freed memory mapped, instead of returning it to the kernel at once.

    A run allocates and frees a frame-sized array or two per frame (0.1-0.2 MB), and with the
    default thresholds those come back as fresh pages, each zeroed and mapped by the kernel (~3 us a
    page here): ~20 page faults per frame in the parent (a 1000-frame slice run: 40 000 -> 22 000
    faults, 0.1-0.2 s less system time).  Freed blocks are reused, so memory stays flat.
    """
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (macOS, musl): nothing to tune
        return
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
    mallopt(M_MMAP_THRESHOLD, 16 << 20)
    mallopt(M_TRIM_THRESHOLD, 256 << 20)


def exit_now(status: int) -> None:
    """Flush what was printed and logged, and end the process at once (no atexit, no teardown)."""
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(status)


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv``; None: the process's own, which a :data:`FAST_EXIT` command
    then ends with :func:`exit_now` (callers passing ``argv`` get the status back)."""
    own = argv is None
    argv = sys.argv[1:] if own else list(argv)
    if own and command_of(argv) in QUIET_START:
        gc.disable()
        reuse_freed_memory()
    status = run_command(argv)
    if own and command_of(argv) in FAST_EXIT:
        exit_now(status)
    return status


def run_command(argv: list[str]) -> int:
    parser = build_parser(command_of(argv))
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    setup_logging(args)
    try:
        status = args.func(args)
    except InputError as exc:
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
