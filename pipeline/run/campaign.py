"""Batch campaigns: many scenes, run sequentially, on local processes or on a dask cluster.

A campaign is either a list of scene configs, or a campaign file (TOML) that lists scenes and/or
sweeps keys over a template scene:

```toml
[campaign]
template = "slice.toml"        # a scene config, relative to this file (needed for [sweep])
[sweep]
"drum.omega_rpm" = [1.0, 2.0, 3.0]   # one scene per value (several keys: every combination)
[[scenes]]
config = "other.toml"          # more scenes, each optionally with overrides
set = ["beads.diameter_mm=3.0"]
```

Outputs: ``DIR/<config stem>.h5`` per listed scene, ``DIR/<campaign stem>_<key>-<value>.h5`` per
sweep point (key = the last part of the dotted key).  Workers only compute: each returns the bytes
of an in-memory HDF5 file and the parent writes it atomically, so only the parent writes files and
an interrupted batch leaves finished outputs intact and no partial file.  A scene whose output holds
the same ``config_hash`` is skipped (``force`` redoes it); a failing scene is reported and the
others go on.
"""
from __future__ import annotations

import io
import itertools
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py

from pipeline.config.schema import apply_overrides, read_toml
from pipeline.errors import USER_ERRORS, ConfigError, InputError
from pipeline.store.writer import atomic_path
from pipeline.config.scene import Scene, scene_from_doc

log = logging.getLogger("drumflow")


@dataclass(frozen=True)
class Job:
    """One scene of a campaign: its name, validated config data and where its output goes."""

    name: str
    doc: dict = field(repr=False)
    base: str
    source: str
    out: str

    def scene(self) -> Scene:
        return scene_from_doc(self.doc, Path(self.base), self.source)


@dataclass(frozen=True)
class Outcome:
    name: str
    status: str      # "done", "skipped" or "failed"
    reason: str = ""
    out: str = ""


def _value_name(v) -> str:
    return str(v).replace("/", "-").replace(" ", "")


def jobs_from(paths: list[str | Path], out_dir: Path) -> list[Job]:
    """Expand configs and campaign files into jobs (validated: a bad config fails the whole batch early)."""
    jobs: list[Job] = []
    for p in map(Path, paths):
        doc = read_toml(p)
        if "campaign" not in doc and "sweep" not in doc and "scenes" not in doc:
            scene = scene_from_doc(doc, p.parent.resolve(), str(p))
            jobs.append(Job(p.stem, scene.doc, str(scene.base), str(p), str(out_dir / f"{p.stem}.h5")))
            continue
        unknown = set(doc) - {"campaign", "sweep", "scenes"}
        if unknown:
            raise ConfigError(f"{p}: unknown campaign table [{sorted(unknown)[0]}] (known: campaign, sweep, scenes)")
        camp = doc.get("campaign", {})
        extra = set(camp) - {"template", "name"}
        if extra:
            raise ConfigError(f"{p}: unknown key campaign.{sorted(extra)[0]} (known: name, template)")
        stem = camp.get("name", p.stem)
        sweep = doc.get("sweep", {})
        if sweep:
            if "template" not in camp:
                raise ConfigError(f"{p}: [sweep] needs campaign.template, the scene to sweep over")
            tpath = (p.parent / camp["template"]).resolve()
            template = read_toml(tpath)
            keys = list(sweep)
            for key in keys:
                if not isinstance(sweep[key], list) or not sweep[key]:
                    raise ConfigError(f"{p}: sweep.{key} must be a non-empty array of values")
            for values in itertools.product(*(sweep[k] for k in keys)):
                sdoc = apply_overrides(template, None)
                for key, value in zip(keys, values):
                    set_key(sdoc, key, value)
                suffix = "_".join(f"{k.split('.')[-1]}-{_value_name(v)}" for k, v in zip(keys, values))
                scene = scene_from_doc(sdoc, tpath.parent, f"{p} ({suffix})")
                jobs.append(Job(f"{stem}_{suffix}", scene.doc, str(scene.base), scene.source,
                                str(out_dir / f"{stem}_{suffix}.h5")))
        for i, entry in enumerate(doc.get("scenes", [])):
            if not isinstance(entry, dict) or "config" not in entry:
                raise ConfigError(f"{p}: scenes[{i}] needs a config = \"SCENE.toml\"")
            cpath = (p.parent / entry["config"]).resolve()
            sdoc = apply_overrides(read_toml(cpath), entry.get("set", []))
            scene = scene_from_doc(sdoc, cpath.parent, str(cpath))
            name = entry.get("name", cpath.stem)
            jobs.append(Job(name, scene.doc, str(scene.base), str(cpath), str(out_dir / f"{name}.h5")))
    names = [j.out for j in jobs]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise ConfigError(f"two scenes would write the same output {sorted(dup)[0]}")
    return jobs


def set_key(doc: dict, dotted: str, value) -> None:
    """Set ``table.key`` in plain TOML data (creating tables as needed)."""
    *tables, key = dotted.split(".")
    node = doc
    for t in tables:
        node = node.setdefault(t, {})
        if not isinstance(node, dict):
            raise ConfigError(f"sweep key {dotted}: {t} is not a table")
    node[key] = value


def existing_hash(path: str | Path) -> str | None:
    try:
        with h5py.File(path, "r") as f:
            return str(f.attrs.get("config_hash", ""))
    except OSError:
        return None


def compute(job: Job) -> tuple[str, bytes | None, str]:
    """Run one job in memory (in any process); returns (status, HDF5 bytes, reason)."""
    from pipeline.run.scene_runner import analyse_into

    try:
        scene = job.scene()
        buf = io.BytesIO()
        with h5py.File(buf, "w") as f:
            analyse_into(scene, f)
        return "done", buf.getvalue(), ""
    except USER_ERRORS as exc:
        return "failed", None, str(exc)
    except Exception as exc:  # a failing scene must not stop the others: report it
        return "failed", None, f"internal error: {type(exc).__name__}: {exc}"


def store(job: Job, data: bytes) -> None:
    """Write a worker's result atomically (the parent only)."""
    with atomic_path(job.out, force=True) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())


def run_batch(jobs: list[Job], *, workers: int = 0, scheduler: str | None = None, force: bool = False,
              progress: bool = False) -> list[Outcome]:
    """Run the jobs; returns one outcome per job, in the jobs' order."""
    from tqdm import tqdm

    outcomes: dict[str, Outcome] = {}
    todo = []
    for job in jobs:
        h = existing_hash(job.out) if Path(job.out).exists() else None
        if h is not None and not force:
            if h == job.scene().hash:
                outcomes[job.name] = Outcome(job.name, "skipped", "output holds the same config_hash", job.out)
            else:
                outcomes[job.name] = Outcome(job.name, "failed", f"{job.out}: output exists with a different config "
                                             "(use --force to replace it)", job.out)
            continue
        if Path(job.out).exists() and h is None and not force:
            outcomes[job.name] = Outcome(job.name, "failed", f"{job.out}: exists and is not a drumflow output", job.out)
            continue
        todo.append(job)
    Path(jobs[0].out).parent.mkdir(parents=True, exist_ok=True) if jobs else None
    bar = tqdm(total=len(todo), desc="batch", unit="scene", disable=not progress)

    def finish(job: Job, status: str, data: bytes | None, reason: str) -> None:
        if status == "done" and data is not None:
            store(job, data)
        outcomes[job.name] = Outcome(job.name, status, reason, job.out)
        bar.update(1)

    interrupted = []

    def on_sigint(signum, frame):
        # a library may swallow the KeyboardInterrupt raised inside it: remember it was asked for
        interrupted.append(True)
        raise KeyboardInterrupt

    import signal
    import threading

    previous = signal.signal(signal.SIGINT, on_sigint) if threading.current_thread() is threading.main_thread() else None
    try:
        if scheduler:
            _run_dask(todo, scheduler, finish)
        elif workers and workers > 1:
            warm_up(todo)
            _run_processes(todo, workers, finish)
        else:
            for job in todo:
                result = compute(job)
                if interrupted:  # the job may have failed because of the interrupt: do not report it
                    raise KeyboardInterrupt
                finish(job, *result)
    finally:
        bar.close()
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    return [outcomes[j.name] for j in jobs if j.name in outcomes]


def warm_up(jobs: list[Job]) -> None:
    """Compile the numba kernels the jobs need into numba's cache here, before the workers start.

    Workers then load them instead of each compiling the same kernels at once (CPU for nothing on a
    cold cache), and numba's cache index, which has no lock between processes, is not rewritten by
    several compiling workers at the same time."""
    from pipeline.run.scene_runner import warm_up as warm

    warm({j.doc["scene"]["kind"] for j in jobs})


def _run_processes(jobs: list[Job], workers: int, finish) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"))
    try:
        futures = {pool.submit(compute, j): j for j in jobs}
        for fut in as_completed(futures):
            finish(futures[fut], *fut.result())
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


def _run_dask(jobs: list[Job], address: str, finish) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise InputError("--scheduler needs dask.distributed: pip install \"drumflow[dask]\"") from None
    try:
        client = Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise InputError(f"--scheduler {address}: cannot reach the dask scheduler ({exc})") from None
    try:
        futures = client.map(compute, jobs, pure=False)
        index = {f.key: j for f, j in zip(futures, jobs)}
        for fut in as_completed(futures):
            finish(index[fut.key], *fut.result())
    except BaseException:
        client.cancel(futures)
        raise
    finally:
        client.close()


def report(outcomes: list[Outcome]) -> str:
    lines = []
    for o in outcomes:
        lines.append(f"{o.status:<8} {o.name}" + (f": {o.reason}" if o.reason else f" -> {o.out}"))
    counts = {s: sum(o.status == s for o in outcomes) for s in ("done", "skipped", "failed")}
    lines.append(f"{counts['done']} done, {counts['skipped']} skipped, {counts['failed']} failed")
    return "\n".join(lines)
