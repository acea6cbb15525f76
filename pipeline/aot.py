"""Kernels compiled ahead of time: numba's ``pycc``, built once per machine, loaded without numba.

A process that loads numba-compiled kernels from numba's cache still pays for numba itself: its
import (~0.15-0.35 s here), its typing and lowering registries (~0.25-0.4 s, scipy.linalg
included) and each kernel's load; measured here 0.5-0.7 s of CPU, a third of a 512-frame drum
run's.  An extension module compiled from the same numba source by ``numba.pycc`` loads in ~1 ms
and needs neither numba nor LLVM at run time.

:func:`load` returns such a module for a kernel module that lists its ``EXPORTS`` (name ->
numba signature; C-ordered arrays), building it on first use into a cache next to the source
(``pipeline/__pycache__``, else ``~/.cache/drumflow``): 10-30 s a module, about a minute for
drumflow's three, as numba's own first compile of them.  The build is keyed by the kernel source,
Python, numpy, numba and this CPU (the code is compiled for the host CPU, as numba's JIT is), so
a changed kernel or another machine builds its own.  Where the build fails (no C compiler) or
``DRUMFLOW_AOT=0``, :func:`load` returns the numba module itself (JIT): the same results, at
numba's start-up cost.  A failed build is remembered (a ``.failed`` file with the reason) and not
tried again for the same key.

The exported functions release the GIL while they run, as the JIT's ``nogil=True`` kernels do
(:func:`releasing_the_gil`): threads run them in parallel.  ``numba.pycc`` is marked "pending
deprecation" (since numba 0.57, with no replacement yet); should it go, :func:`load` falls back
to the JIT on its own (the build's ImportError is a failed build).
"""
from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib
import importlib.machinery
import importlib.util
import logging
import os
import sys
import sysconfig
from pathlib import Path
from types import ModuleType

log = logging.getLogger("drumflow")

ENV_SWITCH = "DRUMFLOW_AOT"  # "0": never build or load compiled modules (numba's JIT instead)
ENV_DIR = "DRUMFLOW_AOT_DIR"  # where to keep the built modules (default: see :func:`cache_dirs`)


def enabled() -> bool:
    """Whether ahead-of-time modules are used (``DRUMFLOW_AOT`` is not "0")."""
    return os.environ.get(ENV_SWITCH, "1") != "0"


@functools.cache
def cpu_signature() -> str:
    """What the compiled code depends on of this machine: the CPU model and its instruction set
    (``/proc/cpuinfo`` on Linux), else the platform's processor name."""
    try:
        with open("/proc/cpuinfo") as fh:
            lines = fh.read().split("\n\n", 1)[0].splitlines()
        keep = [ln for ln in lines if ln.split(":")[0].strip() in ("vendor_id", "model name", "flags")]
        if keep:
            return "\n".join(keep)
    except OSError:
        pass
    import platform

    return f"{platform.machine()} {platform.processor()}"


def _package_stamp(name: str) -> str:
    """A package's location and version marker without importing it: its ``__init__``'s path, size
    and modification time (an upgrade changes them)."""
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        return f"{name}: absent"
    st = os.stat(spec.origin)
    return f"{spec.origin} {st.st_size} {st.st_mtime_ns}"


def build_key(source: Path) -> str:
    """16 hex digits naming one build of the kernels in ``source`` on this machine and installation."""
    h = hashlib.sha256()
    h.update(source.read_bytes())
    for part in (sys.version, sys.implementation.cache_tag, sysconfig.get_config_var("EXT_SUFFIX") or "",
                 _package_stamp("numpy"), _package_stamp("numba"), cpu_signature()):
        h.update(b"\0" + str(part).encode())
    return h.hexdigest()[:16]


def cache_dirs(source: Path) -> list[Path]:
    """Where built modules are kept, in order of preference: ``DRUMFLOW_AOT_DIR`` if set, the
    source's ``__pycache__``, the user's cache (``$XDG_CACHE_HOME`` or ``~/.cache``)/drumflow."""
    if os.environ.get(ENV_DIR):
        return [Path(os.environ[ENV_DIR])]
    user = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "drumflow"
    return [source.parent / "__pycache__", user]


def compiled_name(module_name: str) -> str:
    """The extension module's name for the kernels of ``module_name`` ("pipeline.x" -> "x_aot")."""
    return module_name.rsplit(".", 1)[-1] + "_aot"


def _import_path(name: str, path: Path) -> ModuleType:
    """Load the extension module ``name`` from the file ``path``."""
    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
    spec = importlib.util.spec_from_file_location(name, str(path), loader=loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


@contextlib.contextmanager
def releasing_the_gil():
    """Make ``numba.pycc`` compile its exports as ``nogil=True`` functions: their Python wrappers
    release the GIL while they run, as the JIT's do, so that threads run them in parallel.

    pycc compiles with default ``Flags`` (``release_gil`` off) and has no option for it; the wrapper
    numba generates honours the flag (``typed_passes``: ``create_cpython_wrapper(flags.release_gil)``),
    so the build swaps in flags with it on.  Tested: the main thread runs Python while a compiled
    kernel runs in another thread.
    """
    import numba.pycc.compiler as pycc_compiler

    base = pycc_compiler.Flags

    class NogilFlags(base):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.release_gil = True

    pycc_compiler.Flags = NogilFlags
    try:
        yield
    finally:
        pycc_compiler.Flags = base


def build(module_name: str, out: Path) -> None:
    """Compile the ``EXPORTS`` of the numba module ``module_name`` with ``numba.pycc`` into the
    extension module file ``out`` (written under a temporary name, then renamed: processes building
    at once each write a whole file)."""
    import tempfile
    import warnings

    kernels = importlib.import_module(module_name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # numba.pycc is "pending deprecation" (no replacement yet)
        from numba.pycc import CC
    name = compiled_name(module_name)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent, prefix=".build-") as tmp:
        cc = CC(name)
        cc.output_dir = tmp
        cc.target_cpu = "host"
        cc.verbose = False
        for fname, sig in kernels.EXPORTS.items():
            cc.export(fname, sig)(getattr(kernels, fname).py_func)
        with warnings.catch_warnings(), releasing_the_gil():
            warnings.simplefilter("ignore")
            cc.compile()
        built = next(Path(tmp).glob(name + "*"))
        os.replace(built, out)


def writable(folder: Path) -> bool:
    """Whether files can be made in ``folder`` (made if missing)."""
    import tempfile

    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder):
            return True
    except OSError:
        return False


@functools.cache
def load(module_name: str) -> ModuleType:
    """The kernels of the numba module ``module_name`` (a module of ``@numba.njit`` functions with an
    ``EXPORTS`` dict), compiled ahead of time (built here on first use), or the numba module itself
    where that is switched off or cannot be built.  Both have the same functions."""
    source = Path(importlib.util.find_spec(module_name).origin)
    if not enabled():
        return importlib.import_module(module_name)
    name = compiled_name(module_name)
    file = f"{name}-{build_key(source)}{sysconfig.get_config_var('EXT_SUFFIX') or '.so'}"
    dirs = cache_dirs(source)
    for d in dirs:
        if (d / file).exists():
            try:
                return _import_path(name, d / file)
            except ImportError as exc:  # a damaged file: built again below
                log.debug("%s: %s", d / file, exc)
    failed = [d / (file + ".failed") for d in dirs if (d / (file + ".failed")).exists()]
    if failed:  # a build failed before: not tried again (delete the file to try again)
        log.debug("%s: numba's JIT (the ahead-of-time build failed before: %s)", module_name, failed[0])
        return importlib.import_module(module_name)
    target = next((d for d in dirs if writable(d)), None)
    if target is None:
        log.warning("could not compile %s ahead of time (none of %s is writable); using numba's JIT",
                    module_name, ", ".join(map(str, dirs)))
        return importlib.import_module(module_name)
    log.info("compiling %s ahead of time into %s (once per machine)", module_name, target)
    try:
        build(module_name, target / file)
        return _import_path(name, target / file)
    except Exception as exc:  # no C compiler, or pycc failed: numba's JIT from now on
        marker = target / (file + ".failed")
        try:
            marker.write_text(f"{type(exc).__name__}: {exc}\n")
        except OSError:
            pass
        log.warning("could not compile %s ahead of time (%s: %s); using numba's JIT (delete %s to try "
                    "again)", module_name, type(exc).__name__, str(exc).splitlines()[0] if str(exc) else "",
                    marker)
        return importlib.import_module(module_name)
