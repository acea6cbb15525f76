"""A run is a short sequence of named stages, each declaring what it reads and what it produces.

One small runner calls them in order, passing products forward in a plain dict, and records each
stage's wall time and a hash of its settings.  Stages are pure functions of their inputs and
settings (no global state), so later tools can skip, cache or distribute them.

Streaming stages (frames -> features -> tracks) pass iterators: a stage's time is what it spends
in its own work, measured by :func:`timed`, which charges each ``next()`` of an upstream iterator
to that upstream stage.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Iterator

from pipeline.config.schema import config_hash


@dataclass(frozen=True)
class Stage:
    """One step of a run: ``run(**{name: product for name in reads}) -> {name: product for name in produces}``."""

    name: str
    reads: tuple[str, ...]
    produces: tuple[str, ...]
    run: Callable[..., dict[str, Any]]
    settings: dict = field(default_factory=dict)

    @property
    def settings_hash(self) -> str:
        return config_hash(json.loads(json.dumps(self.settings, default=str)))


class Clock:
    """Seconds per stage, charged exclusively (time in an upstream iterator is not counted twice)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._stack: list[str] = []

    def charge(self, name: str, dt: float) -> None:
        self.seconds[name] = self.seconds.get(name, 0.0) + dt

    def run(self, name: str, fn: Callable[[], Any]) -> Any:
        t0 = time.perf_counter()
        self._stack.append(name)
        try:
            return fn()
        finally:
            self._stack.pop()
            self.charge(name, time.perf_counter() - t0)
            if self._stack:  # the enclosing stage must not be charged for this one
                self.charge(self._stack[-1], -(time.perf_counter() - t0))


def timed(items: Iterable, name: str, clock: Clock) -> Iterator:
    """Iterate ``items`` charging the time of each ``next()`` to stage ``name``."""
    it = iter(items)
    while True:
        try:
            item = clock.run(name, lambda: next(it))
        except StopIteration:
            return
        yield item


def run_stages(stages: list[Stage], products: dict[str, Any], clock: Clock | None = None) -> tuple[dict[str, Any], Clock]:
    """Run ``stages`` in order on the initial ``products``; returns all products and the clock."""
    clock = clock or Clock()
    products = dict(products)
    for stage in stages:
        missing = [r for r in stage.reads if r not in products]
        if missing:
            raise KeyError(f"stage {stage.name} needs {missing}, which no earlier stage produced")
        out = clock.run(stage.name, lambda: stage.run(**{r: products[r] for r in stage.reads}))
        unknown = set(out) - set(stage.produces)
        if unknown:
            raise KeyError(f"stage {stage.name} produced undeclared {sorted(unknown)}")
        products.update(out)
    return products, clock


# What each stage stores in an output, for the checksum recorded in ``/stages/<name>`` (attr
# ``data_sha256``) and verified before ``--update`` reuses the stage.  The track stage owns the
# raw window columns, the centre histogram, the counts it read them with and the per-bead tables;
# the profile stage the layer profiles and the window columns in mm; the fit stage every other
# ``/slice`` attribute.
TRACK_ATTRS = ("n_frames", "n_frames_located", "n_features", "frame_shape")
RAW_WINDOW_COLUMNS = ("x_px", "y_px", "vx_px", "vy_px", "length", "t_frame")


def stored_data() -> dict:
    """``stage name -> tuple of`` :class:`pipeline.store.writer.Stored`: the stage's share of an output."""
    from pipeline.store.writer import Stored

    return {
        "track": (Stored("/slice/windows", datasets=RAW_WINDOW_COLUMNS, attrs=()),
                  Stored("/slice", datasets=("centre_histogram",), attrs=TRACK_ATTRS),
                  Stored("/features", optional=True), Stored("/tracks", optional=True)),
        "profile": (Stored("/slice/profile"), Stored("/slice/windows", exclude=RAW_WINDOW_COLUMNS)),
        "fit": (Stored("/slice", datasets=(), exclude=TRACK_ATTRS),),
        "interfaces": (Stored("/interfaces", exclude=("curvilinear",), recursive=True),),
        "curvilinear": (Stored("/interfaces/curvilinear", recursive=True),),
        "closures": (Stored("/closures", recursive=True),),
    }
