"""Batch campaigns: many scenes, run sequentially, on local processes or on a dask cluster.

A campaign is either a list of scene configs, or a campaign file (TOML) that lists scenes and/or
sweeps keys over a template scene:

```toml
[campaign]
name = "rpm"                   # optional: the output stem (default: the file's stem)
template = "slice.toml"        # a scene config, relative to this file (needed for [sweep])
[sweep]
"drum.omega_rpm" = [1.0, 2.0, 3.0]   # one scene per value (several keys: every combination)
[[scenes]]
config = "other.toml"          # more scenes, each optionally with overrides and a name
set = ["beads.diameter_mm=3.0"]
name = "other-3mm"
```

Outputs: ``DIR/<config stem>.h5`` per listed scene (``DIR/<name>.h5`` when it has a name),
``DIR/<campaign stem>_<key>-<value>.h5`` per sweep point (key = the last part of the dotted key).
Every name must be a plain file stem, so that no output lands outside ``DIR``; a batch holds at
most :data:`MAX_SCENES` scenes, refused up front beyond that.

Workers only compute: each returns the bytes of an in-memory HDF5 file and the parent checks them
(:func:`verify_payload`) and writes them atomically, so only the parent writes files and an
interrupted batch leaves finished outputs intact and no partial file.  A scene whose output holds
the same ``config_hash`` and the same ``inputs_hash`` (what identifies the frames it read,
:func:`inputs_hash`) is skipped (``force`` redoes it); a failing scene is reported and the others go
on; a full disk or an unwritable output folder stops the whole batch.
"""
from __future__ import annotations

import contextlib
import dataclasses
import errno
import io
import itertools
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py

from pipeline.config.schema import apply_overrides, config_hash, read_toml
from pipeline.errors import USER_ERRORS, ConfigError, InputError, StorageError
from pipeline.store.writer import atomic_path
from pipeline.config.scene import TABLES, Scene, scene_from_doc, scene_views

log = logging.getLogger("drumflow")

MAX_SCENES = 10_000
"""The most scenes one batch runs; a campaign that expands to more is refused before anything runs."""

MAX_NAME_CHARS = 200
"""The longest output stem (the file name, its ``.h5`` and the temporary file's affixes stay under
the 255 bytes most file systems allow)."""

NO_WORKER_TIMEOUT_S = 60.0
"""Default of ``timeout`` for dask: how long the cluster may have no worker before the scenes not
done are given up."""

POLL_S = 0.5          # dask: how often the parent looks at its futures
HEARTBEAT_S = 2.0     # dask: how often it asks the scheduler how many workers it has

INPUTS_ATTR = "inputs_hash"
"""Root attribute of a batch output: :func:`inputs_hash` of the inputs it was computed from."""

STOP_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES}
"""Write errors that concern the output folder as a whole (full disk, quota, read-only, no
permission): every later scene would fail the same way, so the batch stops."""

KIND_PRODUCTS = {"slice": ("slice", "timing"), "drum": ("interfaces", "closures", "timing")}
"""The groups an output of each kind of scene must hold."""


@dataclass(frozen=True)
class Job:
    """One scene of a campaign: its name, validated config data and where its output goes.

    ``inputs`` is :func:`inputs_hash` of the scene as the parent saw it before the scene ran
    (filled by :func:`run_batch`; empty until then)."""

    name: str
    doc: dict = field(repr=False)
    base: str
    source: str
    out: str
    inputs: str = ""

    def scene(self) -> Scene:
        return scene_from_doc(self.doc, Path(self.base), self.source)


@dataclass(frozen=True)
class Outcome:
    """What became of one job: ``status`` "done", "skipped" or "failed", the one-line ``reason`` (for
    a skip or a failure) and the output path."""

    name: str
    status: str      # "done", "skipped" or "failed"
    reason: str = ""
    out: str = ""


def _value_name(v) -> str:
    return str(v).replace("/", "-").replace(" ", "")


def check_name(name, where: str) -> str:
    """Return ``name`` if it is a plain file stem, else raise a :class:`ConfigError` naming ``where``.

    A plain stem has no folder part (no ``/`` or ``\\``, not absolute, not ``..``), does not start
    with a dot (hidden files and the writer's temporary files do), has no control characters and at
    most :data:`MAX_NAME_CHARS` characters, so that ``DIR/<name>.h5`` is a file directly in ``DIR``.

    Examples
    --------
    >>> check_name("rpm_omega_rpm-2.0", "campaign.name")
    'rpm_omega_rpm-2.0'
    """
    if not isinstance(name, str):
        raise ConfigError(f"{where} must be a string (a file stem), got {name!r}")
    bad = (not name.strip() or name.startswith(".") or "/" in name or "\\" in name
           or len(name) > MAX_NAME_CHARS or any(ord(c) < 32 or ord(c) == 127 for c in name))
    if bad:
        raise ConfigError(f"{where} = {name!r} is not a plain file stem (no folders, no leading dot, "
                          f"at most {MAX_NAME_CHARS} characters): every output stays in --out-dir")
    return name


def _string(value, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where} must be a non-empty string, got {value!r}")
    return value


SCENE_ENTRY_KEYS = ("config", "name", "set")
CAMPAIGN_KEYS = ("name", "template")


def jobs_from(paths: list[str | Path], out_dir: Path, *, max_scenes: int = MAX_SCENES) -> list[Job]:
    """Expand configs and campaign files into jobs, validated before anything runs.

    Parameters
    ----------
    paths : list of path
        Scene configs and campaign files.
    out_dir : Path
        The folder of the outputs.
    max_scenes : int
        The most scenes accepted (:data:`MAX_SCENES`); a sweep is counted before it is expanded,
        so a huge one is refused at once.

    Raises
    ------
    ConfigError
        A bad config or campaign file (an unknown key, a name that is not a plain file stem, too
        many scenes, two scenes writing one output or being the same scene): the whole batch is
        refused, naming the problem.
    """
    out_dir = Path(out_dir)
    jobs: list[Job] = []
    scenes: list[Scene] = []

    def room(n: int, what: str, count: str = "") -> None:
        if len(jobs) + n > max_scenes:
            count = count or f"{len(jobs) + n} scenes"
            raise ConfigError(f"{what}: {count}, more than the {max_scenes} scenes a batch runs at most "
                              "(split the campaign)")

    for p in map(Path, paths):
        doc = read_toml(p)
        if "campaign" not in doc and "sweep" not in doc and "scenes" not in doc:
            scene = scene_from_doc(doc, p.parent.resolve(), str(p))
            name = check_name(p.stem, f"{p}: the config's stem")
            room(1, str(p))
            jobs.append(Job(name, scene.doc, str(scene.base), str(p), str(out_dir / f"{name}.h5")))
            scenes.append(scene)
            continue
        unknown = set(doc) - {"campaign", "sweep", "scenes"}
        if unknown:
            raise ConfigError(f"{p}: unknown campaign table [{sorted(unknown)[0]}] (known: campaign, sweep, scenes)")
        camp = doc.get("campaign", {})
        if not isinstance(camp, dict):
            raise ConfigError(f"{p}: [campaign] must be a table")
        extra = set(camp) - set(CAMPAIGN_KEYS)
        if extra:
            raise ConfigError(f"{p}: unknown key campaign.{sorted(extra)[0]} (known: {', '.join(CAMPAIGN_KEYS)})")
        stem = check_name(camp.get("name", p.stem), f"{p}: campaign.name")
        sweep = doc.get("sweep", {})
        if not isinstance(sweep, dict):
            raise ConfigError(f"{p}: [sweep] must be a table of arrays")
        if sweep:
            if "template" not in camp:
                raise ConfigError(f"{p}: [sweep] needs campaign.template, the scene to sweep over")
            tpath = (p.parent / _string(camp["template"], f"{p}: campaign.template")).resolve()
            template = read_toml(tpath)
            keys = list(sweep)
            for key in keys:
                if not isinstance(sweep[key], list) or not sweep[key]:
                    raise ConfigError(f"{p}: sweep.{key} must be a non-empty array of values")
            count = math.prod(len(sweep[k]) for k in keys)
            room(count, str(p), f"the sweep has {count} combinations ({' x '.join(str(len(sweep[k])) for k in keys)})"
                 + (f" after {len(jobs)} other scenes" if jobs else ""))
            for values in itertools.product(*(sweep[k] for k in keys)):
                sdoc = apply_overrides(template, None)
                for key, value in zip(keys, values):
                    set_key(sdoc, key, value)
                suffix = "_".join(f"{k.split('.')[-1]}-{_value_name(v)}" for k, v in zip(keys, values))
                name = check_name(f"{stem}_{suffix}", f"{p}: the output stem of sweep point {suffix!r}")
                scene = scene_from_doc(sdoc, tpath.parent, f"{p} ({suffix})")
                jobs.append(Job(name, scene.doc, str(scene.base), scene.source, str(out_dir / f"{name}.h5")))
                scenes.append(scene)
        entries = doc.get("scenes", [])
        if not isinstance(entries, list):
            raise ConfigError(f"{p}: scenes must be an array of tables ([[scenes]])")
        room(len(entries), f"{p}: [[scenes]]")
        for i, entry in enumerate(entries):
            if not isinstance(entry, dict) or "config" not in entry:
                raise ConfigError(f"{p}: scenes[{i}] needs a config = \"SCENE.toml\"")
            extra = set(entry) - set(SCENE_ENTRY_KEYS)
            if extra:
                raise ConfigError(f"{p}: unknown key scenes[{i}].{sorted(extra)[0]} (known: {', '.join(SCENE_ENTRY_KEYS)})")
            cpath = (p.parent / _string(entry["config"], f"{p}: scenes[{i}].config")).resolve()
            overrides = entry.get("set", [])
            if not isinstance(overrides, list) or not all(isinstance(s, str) for s in overrides):
                raise ConfigError(f"{p}: scenes[{i}].set must be an array of \"KEY=VALUE\" strings")
            name = check_name(entry.get("name", cpath.stem), f"{p}: scenes[{i}].name")
            sdoc = apply_overrides(read_toml(cpath), overrides)
            scene = scene_from_doc(sdoc, cpath.parent, str(cpath))
            jobs.append(Job(name, scene.doc, str(scene.base), str(cpath), str(out_dir / f"{name}.h5")))
            scenes.append(scene)
    check_unique(jobs, scenes)
    return jobs


def input_paths(scene: Scene) -> list[Path]:
    """The files and folders a scene's analysis reads: its frames (or each view's frames) and, for
    a drum scene, the slice result ``closure.slice`` it takes gamma_dot from."""
    views = scene_views(scene)
    if views:
        paths = [Path(v.frames) if Path(v.frames).is_absolute() else scene.base / v.frames for v in views]
    else:
        paths = [scene.frames_path]
    if scene.scene.kind == "drum" and scene.closure.slice:
        c = Path(scene.closure.slice)
        paths.append(c if c.is_absolute() else scene.base / c)
    return paths


def scene_key(scene: Scene) -> tuple:
    """What makes two scenes the same analysis: every validated setting (numbers compared as
    values: ``3`` and ``3.0`` are one setting) and the resolved paths of the inputs."""
    sections = tuple(getattr(scene, name) for name in TABLES)
    return sections, tuple(scene_views(scene)), tuple(str(p.resolve()) for p in input_paths(scene))


def check_unique(jobs: list[Job], scenes: list[Scene] | None = None) -> None:
    """Refuse two jobs writing one output, or two jobs that are the same scene (in linear time:
    one set of outputs, one of :func:`scene_key`).  ``scenes``: the jobs' validated scenes, if at hand.

    Raises
    ------
    ConfigError
        Naming the output, or the two scenes.
    """
    outs: set[str] = set()
    seen: dict[tuple, str] = {}
    for i, job in enumerate(jobs):
        if job.out in outs:
            raise ConfigError(f"two scenes would write the same output {job.out} (outputs are named after "
                              "their configs: list them in a campaign file with [[scenes]] name = \"...\")")
        outs.add(job.out)
        key = scene_key(scenes[i] if scenes is not None else job.scene())
        if key in seen:
            raise ConfigError(f"scenes {seen[key]} and {job.name} are the same scene (same settings and frames): "
                              "list it once")
        seen[key] = job.name


def set_key(doc: dict, dotted: str, value) -> None:
    """Set ``table.key`` in plain TOML data (creating tables as needed)."""
    *tables, key = dotted.split(".")
    node = doc
    for t in tables:
        node = node.setdefault(t, {})
        if not isinstance(node, dict):
            raise ConfigError(f"sweep key {dotted}: {t} is not a table")
    node[key] = value


def inputs_hash(scene: Scene, cache: dict | None = None) -> str:
    """A hash of what identifies a scene's inputs: for each of :func:`input_paths`, its resolved path
    and :func:`pipeline.run.planner.frames_identity` (file names, sizes, modification times).

    The same config beside other frames, or frames replaced in place, give another hash, so a batch
    does not take an old output for theirs.  ``cache`` (path -> identity) spares re-reading one
    folder for the many points of a sweep; leave it out for a fresh look.
    """
    from pipeline.run.planner import frames_identity

    parts = []
    for p in input_paths(scene):
        resolved = str(Path(p).resolve())
        if cache is not None and resolved in cache:
            ident = cache[resolved]
        else:
            ident = frames_identity(Path(p))
            if cache is not None:
                cache[resolved] = ident
        parts.append({"path": resolved, "identity": ident})
    return config_hash({"inputs": parts})


def existing_hash(path: str | Path) -> str | None:
    """The ``config_hash`` of an existing output ("" if it has none), or None if it is no HDF5 file."""
    try:
        with h5py.File(path, "r") as f:
            return str(f.attrs.get("config_hash", ""))
    except OSError:
        return None


def _attr(f, name: str) -> str | None:
    v = f.attrs.get(name)
    if v is None:
        return None
    return v.decode() if isinstance(v, bytes) else str(v)


def expected_config_hashes(scene: Scene, stored_config: str | None) -> set[str]:
    """The ``config_hash`` values an output of ``scene`` may hold: the scene's own, and, when the
    config leaves ``scene.fps`` to the camera file, the scene's with the frame rate the output's
    stored config records (a run fills it in before hashing)."""
    out = {scene.hash}
    if scene.scene.fps is None and stored_config:
        import tomllib

        from pipeline.config.scene import with_fps

        try:
            fps = tomllib.loads(stored_config)["scene"]["fps"]
            out.add(with_fps(scene, float(fps)).hash)
        except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError, InputError):
            pass
    return out


def check_output(f: h5py.File, job: Job, scene: Scene | None = None, *,
                 by_value: bool = False) -> tuple[str, str] | None:
    """Does the open HDF5 file ``f`` hold the output of ``job``?  None if it does, else (what, why).

    ``what`` is "format" (not a drumflow output of this format version, or groups missing),
    "config" (another config) or "inputs" (other inputs, or no record of them).  Checked: the root
    attrs ``format_version``, ``config_hash`` (:func:`expected_config_hashes`), ``inputs_hash``
    (against ``job.inputs``) and ``products``, every product listed being there, and the groups
    every output of the scene's kind holds (:data:`KIND_PRODUCTS`, and ``/features`` and
    ``/tracks`` when the config asks for them).  ``by_value``: a config of another text but the
    same values is the same config (:func:`pipeline.run.planner.same_values`), as for an output
    already on disk; a worker's result must carry the job's own hash.
    """
    from pipeline.run.planner import same_values
    from pipeline.store.writer import FORMAT_VERSION

    scene = scene or job.scene()
    version = _attr(f, "format_version")
    if version is None:
        return "format", "no format_version attribute: not a drumflow output"
    if version != FORMAT_VERSION:
        return "format", f"format_version {version}, not {FORMAT_VERSION}"
    if (_attr(f, "config_hash") not in expected_config_hashes(scene, _attr(f, "config"))
            and not (by_value and same_values(scene, _attr(f, "config")))):
        return "config", "it holds another config_hash"
    stored = _attr(f, INPUTS_ATTR)
    if not stored:
        return "inputs", "it does not record which frames it was computed from (no inputs_hash)"
    if stored != job.inputs:
        return "inputs", "it was computed from other frames (or they changed since)"
    products = _attr(f, "products")
    if products is None:
        return "format", "no products attribute"
    listed = [g for g in products.split(",") if g]
    wanted = list(KIND_PRODUCTS.get(scene.scene.kind, ()))
    if scene.scene.kind == "slice":
        wanted += [g for g, on in (("features", scene.output.features), ("tracks", scene.output.tracks)) if on]
    for g in wanted:
        if g not in listed:
            return "format", f"products lacks {g}"
    for g in listed:
        if g not in f:
            return "format", f"product /{g} is missing"
    return None


def verify_payload(job: Job, data) -> str | None:
    """Check a worker's result before it is written: None if good, else the reason (one line).

    The bytes must open as HDF5 and pass :func:`check_output` for ``job``, so a truncated, corrupt
    or mixed-up result (another scene's, another config's, another format version's) is a failed
    scene rather than a trusted output.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)) or len(data) == 0:
        return "the worker returned no HDF5 data"
    try:
        f = h5py.File(io.BytesIO(bytes(data)), "r")
    except Exception:  # h5py raises OSError for anything that is not a readable HDF5 file
        return f"the worker's result ({len(data)} bytes) is not a readable HDF5 file"
    try:
        fault = check_output(f, job)
    except Exception as exc:  # a damaged file can fail anywhere while it is read
        return f"the worker's result cannot be read ({type(exc).__name__}: {exc})"
    finally:
        f.close()
    return None if fault is None else f"the worker's result does not verify: {fault[1]}"


def existing_outcome(job: Job) -> Outcome | None:
    """What to do about an output already at ``job.out`` (without ``force``): None if there is none,
    "skipped" if it verifies as this job's output (:func:`check_output`), else "failed" saying why
    (nothing is overwritten without ``force``)."""
    out = Path(job.out)
    if not out.exists() and not out.is_symlink():
        return None
    try:
        f = h5py.File(out, "r")
    except OSError:
        return Outcome(job.name, "failed", f"{job.out}: exists and is not a drumflow output (use --force to replace it)",
                       job.out)
    try:
        fault = check_output(f, job, by_value=True)  # an existing output: its config compared by value
    except Exception as exc:
        fault = ("format", f"it cannot be read ({type(exc).__name__})")
    finally:
        f.close()
    if fault is None:
        return Outcome(job.name, "skipped", "output holds the same config_hash and inputs_hash", job.out)
    what, why = fault
    if what == "config":
        return Outcome(job.name, "failed", f"{job.out}: output exists with a different config "
                       "(use --force to replace it)", job.out)
    return Outcome(job.name, "failed", f"{job.out}: output exists but {why} (use --force to replace it)"
                   if what == "inputs" else f"{job.out}: output exists but does not verify: {why} "
                   "(use --force to replace it)", job.out)


def compute(job: Job) -> tuple[str, bytes | None, str]:
    """Run one job in memory (in any process); returns (status, HDF5 bytes, reason).

    The output records ``job.inputs`` (computed here if empty) as its ``inputs_hash``."""
    from pipeline.run.scene_runner import analyse_into

    try:
        scene = job.scene()
        buf = io.BytesIO()
        with h5py.File(buf, "w") as f:
            analyse_into(scene, f)
            f.attrs[INPUTS_ATTR] = job.inputs or inputs_hash(scene)
        return "done", buf.getvalue(), ""
    except USER_ERRORS as exc:
        return "failed", None, str(exc)
    except Exception as exc:  # a failing scene must not stop the others: report it
        return "failed", None, f"internal error: {type(exc).__name__}: {exc}"


def _write_bytes(path: Path, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def store(job: Job, data: bytes, force: bool = True) -> None:
    """Write a worker's result atomically (the parent only).

    ``force=False`` refuses to replace an output that appeared while the scene ran."""
    with atomic_path(job.out, force=force) as tmp:
        _write_bytes(tmp, data)


class BatchStopped(InputError):
    """The output folder cannot take any more outputs (full disk, quota, read-only, no permission):
    the batch stops; finished outputs stay intact."""


@contextlib.contextmanager
def _stop_signals_interrupt(received: list):
    """While the block runs (in the main thread), SIGINT, SIGTERM and SIGHUP raise
    KeyboardInterrupt, and are remembered in ``received`` in case a library swallows the exception.

    A handler installed before (the command line's) is called first, so it learns of the signal
    too; a signal that is ignored (SIGHUP under ``nohup``) stays ignored.  The previous handlers are
    restored after."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}

    def on_signal(signum, frame):
        received.append(signum)
        handler = previous.get(signum)
        if callable(handler):
            handler(signum, frame)  # raises KeyboardInterrupt (default_int_handler, the CLI's)
        raise KeyboardInterrupt

    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is None or signal.getsignal(sig) == signal.SIG_IGN:
            continue
        previous[sig] = signal.signal(sig, on_signal)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


def run_batch(jobs: list[Job], *, workers: int = 0, scheduler: str | None = None, force: bool = False,
              progress: bool = False, timeout: float | None = None, security=None,
              announce: bool = False) -> list[Outcome]:
    """Run the jobs; returns one outcome per job, in the jobs' order.

    Parameters
    ----------
    jobs : list of Job
        From :func:`jobs_from`.
    workers : int
        Local worker processes (0 or 1: in this process, one scene after the other).
    scheduler : str, optional
        The address of a dask.distributed scheduler (``tcp://HOST:PORT``, ``tls://HOST:PORT``).
    force : bool
        Replace existing outputs (else one that verifies is skipped, any other is a failure).
    progress : bool
        Show a progress bar.
    timeout : float, optional
        Dask only: seconds the cluster may have no worker before the scenes not done are reported
        failed (default :data:`NO_WORKER_TIMEOUT_S`).
    security : distributed.security.Security, optional
        Dask only: TLS certificates for the scheduler (:func:`tls_security`); None takes dask's
        configuration (``distributed.comm.tls.*``).
    announce : bool
        Log (info) how many scenes run, and where, when they start: a long campaign says at once
        what it is doing.

    Raises
    ------
    KeyboardInterrupt
        On SIGINT, SIGTERM or SIGHUP: workers are stopped, finished outputs stay, no partial file.
    BatchStopped
        When an output cannot be written for a reason every other would share (a full disk).
    InputError
        A dask scheduler that cannot be reached.
    """
    from tqdm import tqdm

    cache: dict = {}
    jobs = [dataclasses.replace(j, inputs=inputs_hash(j.scene(), cache)) for j in jobs]
    outcomes: dict[str, Outcome] = {}
    todo = []
    for job in jobs:
        known = None if force else existing_outcome(job)
        if known is not None:
            outcomes[job.name] = known
        else:
            todo.append(job)
    if jobs:
        folder = Path(jobs[0].out).parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"{folder}: cannot create the output folder ({exc.strerror or exc})") from None
    bar = tqdm(total=len(todo), desc="batch", unit="scene", disable=not progress)

    def finish(job: Job, status: str, data: bytes | None, reason: str) -> None:
        if status == "done":
            fault = verify_payload(job, data)
            if fault is None and inputs_hash(job.scene()) != job.inputs:
                fault = "its frames changed while it ran (run the batch again)"
            if fault is not None:
                status, reason = "failed", f"not written: {fault}"
            else:
                try:
                    store(job, data, force=force)  # without force, one that appeared meanwhile stays
                except StorageError as exc:
                    if exc.errno in STOP_ERRNOS:
                        done = sum(o.status == "done" for o in outcomes.values())
                        raise BatchStopped(f"{exc}: the batch stops here ({done} scene(s) written before it; "
                                           "finished outputs are intact, no partial file)") from None
                    status, reason = "failed", str(exc)
                except InputError as exc:
                    status, reason = "failed", str(exc)
                except OSError as exc:  # not the storage's (atomic_path turns those into StorageError)
                    status, reason = "failed", f"{job.out}: cannot write ({exc.strerror or exc})"
        outcomes[job.name] = Outcome(job.name, status, reason, job.out)
        bar.update(1)

    def started() -> None:
        if announce:
            where = f"on {scheduler}" if scheduler else (f"on {workers} processes" if workers > 1 else "in sequence")
            log.info(f"batch: {len(jobs)} scene(s), {len(todo)} to run {where}")

    received: list = []
    try:
        with _stop_signals_interrupt(received):
            if not todo:
                pass
            elif scheduler:
                _run_dask(todo, scheduler, finish, timeout=NO_WORKER_TIMEOUT_S if timeout is None else timeout,
                          security=security, connected=started)
            elif workers and workers > 1:
                started()
                warm_up(todo)
                _run_processes(todo, workers, finish)
            else:
                started()
                for job in todo:
                    result = compute(job)
                    if received:  # the job may have failed because of the interrupt: do not report it
                        raise KeyboardInterrupt
                    finish(job, *result)
    finally:
        bar.close()
    return [outcomes[j.name] for j in jobs if j.name in outcomes]


def warm_up(jobs: list[Job]) -> None:
    """Compile the numba kernels the jobs need into numba's cache here, before the workers start.

    Workers then load them instead of each compiling the same kernels at once (CPU for nothing on a
    cold cache), and numba's cache index, which has no lock between processes, is not rewritten by
    several compiling workers at the same time.  The warm-up records the cache files in drumflow's
    manifest (:mod:`pipeline.kernel_cache`), against which each worker verifies them."""
    from pipeline.run.scene_runner import warm_up as warm

    warm({j.doc["scene"]["kind"] for j in jobs})


def stop_pool(pool) -> None:
    """Stop a process pool now: cancel the scenes not started and terminate its workers (killed if
    they are still alive after 5 s), so that none is left computing, or blocked on a pipe nobody
    reads, after the parent has gone."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.terminate()
    deadline = time.monotonic() + 5.0
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(max(0.1, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(1.0)


def _run_processes(jobs: list[Job], workers: int, finish) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))
    try:
        futures = {pool.submit(compute, j): j for j in jobs}
        log.debug("batch: worker processes %s", " ".join(str(p) for p in sorted(getattr(pool, "_processes", None) or {})))
        for fut in as_completed(futures):
            try:
                result = fut.result()
            except Exception as exc:  # the pool broke: its worker was killed (out of memory, a signal)
                result = ("failed", None, f"its worker process died ({type(exc).__name__}: {exc})")
            finish(futures[fut], *result)
    except BaseException:
        stop_pool(pool)
        raise
    pool.shutdown()


def tls_security(ca_file: str | None, cert: str | None = None, key: str | None = None):
    """A ``distributed.security.Security`` for a TLS scheduler (``tls://HOST:PORT``).

    Parameters
    ----------
    ca_file : str
        The certificate authority that signed the scheduler's certificate (PEM).
    cert, key : str, optional
        This client's certificate and private key (PEM), given together: the scheduler
        authenticates the client by them (mutual TLS).

    Raises
    ------
    InputError
        A missing file, a key without its certificate, or no dask.distributed.
    """
    if not ca_file:
        raise InputError("--tls-ca-file is needed with --tls-cert/--tls-key (the authority that signed the scheduler's certificate)")
    if bool(cert) != bool(key):
        raise InputError("--tls-cert and --tls-key go together (this client's certificate and its private key)")
    for flag, path in (("--tls-ca-file", ca_file), ("--tls-cert", cert), ("--tls-key", key)):
        if path and not Path(path).is_file():
            raise InputError(f"{flag} {path}: file not found")
    try:
        from distributed.security import Security
    except ImportError:
        raise InputError("TLS to a dask scheduler needs dask.distributed: pip install \"drumflow[dask]\"") from None
    kwargs = {"tls_ca_file": str(ca_file)}
    if cert:
        kwargs.update(tls_client_cert=str(cert), tls_client_key=str(key))
    try:
        return Security(require_encryption=True, **kwargs)
    except Exception as exc:
        raise InputError(f"TLS options: {type(exc).__name__}: {exc}") from None


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


@contextlib.contextmanager
def _quiet_dask_logs():
    """Dask's own log lines (lost connections, reconnection attempts) are left out unless -v: the
    batch reports each scene's fate in its summary."""
    if log.isEnabledFor(logging.DEBUG):
        yield
        return
    names = ["distributed"] + [n for n in logging.root.manager.loggerDict if n.startswith("distributed.")]
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def _dask_result(fut) -> tuple[str, bytes | None, str]:
    """A finished dask future's (status, bytes, reason); a cancelled or failed one is a failed scene."""
    from concurrent.futures import CancelledError

    try:
        return fut.result()
    except CancelledError as exc:
        why = getattr(exc, "reason", "")
        if why == "scheduler-connection-lost":
            return "failed", None, "not run: the connection to the dask scheduler was lost"
        return "failed", None, f"not run: dask cancelled it ({why or exc})"
    except Exception as exc:  # a worker killed too often (KilledWorker), an error in transit
        return "failed", None, f"dask: {_one_line(exc)}"


def _worker_count(client) -> int | None:
    """How many workers the scheduler has, or None if it does not answer within a heartbeat."""
    try:
        return len(client.nthreads(callback_timeout=HEARTBEAT_S))
    except Exception:
        return None


def _run_dask(jobs: list[Job], address: str, finish, *, timeout: float, security=None, connected=None) -> None:
    import asyncio
    from concurrent.futures import CancelledError

    try:
        from distributed import Client, wait
    except ImportError:
        raise InputError("--scheduler needs dask.distributed: pip install \"drumflow[dask]\"") from None
    with _quiet_dask_logs():
        try:
            client = Client(address, timeout="10s", security=security)
        except Exception as exc:  # a bad address, an unknown scheme, TLS refused, nobody listening
            raise InputError(f"--scheduler {address}: cannot connect to the dask scheduler ({_one_line(exc)})") from None
        pending: dict = {}
        try:
            if connected is not None:
                connected()
            futures = client.map(compute, jobs, pure=False)
            pending = {f.key: (f, j) for f, j in zip(futures, jobs)}
            no_worker_since = None
            next_check = time.monotonic()
            while pending:
                try:
                    wait([f for f, _ in pending.values()], timeout=POLL_S, return_when="FIRST_COMPLETED")
                except (TimeoutError, asyncio.TimeoutError, CancelledError):
                    pass  # nothing finished in this interval, or a scene was cancelled: looked at below
                except Exception:  # the client is going (scheduler lost): the heartbeat decides
                    time.sleep(POLL_S)
                for key, (fut, job) in list(pending.items()):
                    if fut.done():
                        del pending[key]
                        finish(job, *_dask_result(fut))
                now = time.monotonic()
                if pending and now >= next_check:
                    next_check = now + HEARTBEAT_S
                    if _worker_count(client):
                        no_worker_since = None
                    else:
                        no_worker_since = no_worker_since if no_worker_since is not None else now
                        if now - no_worker_since >= timeout:
                            for fut, job in pending.values():
                                finish(job, "failed", None, f"not run: the dask cluster has had no worker for "
                                                            f"{timeout:g} s (see --timeout)")
                            with contextlib.suppress(Exception):
                                client.cancel([f for f, _ in pending.values()])
                            pending = {}
        except BaseException:
            with contextlib.suppress(Exception):
                client.cancel([f for f, _ in pending.values()])
            raise
        finally:
            with contextlib.suppress(Exception):
                client.close(timeout=5)


def report(outcomes: list[Outcome]) -> str:
    """The summary: one line per scene (done with its output, skipped or failed with the reason) and
    the counts."""
    lines = []
    for o in outcomes:
        lines.append(f"{o.status:<8} {o.name}" + (f": {o.reason}" if o.reason else f" -> {o.out}"))
    counts = {s: sum(o.status == s for o in outcomes) for s in ("done", "skipped", "failed")}
    lines.append(f"{counts['done']} done, {counts['skipped']} skipped, {counts['failed']} failed")
    return "\n".join(lines)
