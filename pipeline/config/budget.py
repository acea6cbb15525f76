"""The memory budget of one run, and an estimate for each allocation a config key drives.

Memory must stay bounded by the movie's frame size and a fixed budget, whatever a key or a file
header claims.  Every array whose size a key decides (the solver's saved states, the steady
drum's points, the slice's layers and density bins) has an estimate here, checked before the work
starts; a key that would need more than :data:`MEMORY_BUDGET_BYTES` is refused with one line::

    solver.save_every_s=1e-06 needs ~24 GiB, more than the 2 GiB budget

Arrays sized by the movie itself (the frames in flight, the bead-centre histogram) are bounded
differently: the frames by the read-ahead's own budget, the histogram by coarsening it to
:data:`HISTOGRAM_BUDGET_BYTES` (:func:`histogram_scale`).  A file header's frame count never sizes
an allocation: the readers count frames by reading when a header is implausible.
"""
from __future__ import annotations

import math

from pipeline.errors import ConfigError

GIB = 1024 ** 3

MEMORY_BUDGET_BYTES = 2 * GIB
"""The most memory one key may make a run allocate (2 GiB), on top of the frames being read."""

HISTOGRAM_BUDGET_BYTES = 256 * 1024 ** 2
"""The most the bead-centre histogram of a slice run may take (256 MiB of float32 cells)."""

HISTOGRAM_CELLS_PER_PX = 4
"""The histogram's resolution (cells per pixel along each axis) when it fits its budget."""

SOLUTION_BYTES_PER_VALUE = 40
"""Bytes per saved cell of a plane or heap solution: R, H and theta (float64), and the copies
made while they are written."""

DRUM_BYTES_PER_POINT = 96
"""Bytes per point of the steady drum: about a dozen float64 arrays from P to Q."""

LAYER_BYTES = 512
"""Bytes per layer (or density bin) of a slice profile: the per-layer sums, the strip areas and
the polygon crossings, with numpy's temporaries."""

STEP_SECONDS_PER_CELL = 60e-9
"""Wall time of one cell update of the dynamic solver (order 2, 2 cores), for time estimates."""


def human_bytes(n: float) -> str:
    """``n`` bytes as a short text (``24 GiB``, ``310 MiB``)."""
    if n >= GIB:
        v, unit = n / GIB, "GiB"
    else:
        v, unit = n / 1024 ** 2, "MiB"
    if not math.isfinite(v) or v >= 1e6:
        return f"{v:.1e} {unit}"
    return f"{v:.2g} {unit}" if v < 10 else f"{v:.0f} {unit}"


def check_budget(key: str, value, nbytes: float, budget: float = MEMORY_BUDGET_BYTES, *, where: str = "") -> None:
    """Refuse ``key=value`` if it needs more than ``budget`` bytes (:class:`ConfigError`, one line;
    ``where`` prefixes it, e.g. the config file's name).

    Examples
    --------
    >>> check_budget("drum.n_points", 2001, 2001 * DRUM_BYTES_PER_POINT)
    >>> check_budget("drum.n_points", 10**8, 10**8 * DRUM_BYTES_PER_POINT)
    Traceback (most recent call last):
    ...
    pipeline.errors.ConfigError: drum.n_points=100000000 needs ~8.9 GiB, more than the 2 GiB budget
    """
    if not nbytes <= budget:
        raise ConfigError(f"{where}{key}={value} needs ~{human_bytes(nbytes)}, more than the {human_bytes(budget)} budget")


def solution_saves(t_end_s: float, save_every_s: float | None) -> float:
    """How many states a plane or heap run saves (as :meth:`closures.solver.Controller.save_times`)."""
    every = save_every_s or t_end_s / 100.0
    return math.floor(t_end_s / every + 1e-9) + 2.0


def solution_bytes(cells: int, t_end_s: float, save_every_s: float | None) -> float:
    """Memory of a plane or heap solution's saved states (bytes)."""
    return float(cells) * solution_saves(t_end_s, save_every_s) * SOLUTION_BYTES_PER_VALUE


def drum_bytes(n_points: int) -> float:
    """Memory of a steady-drum solution of ``n_points`` points (bytes)."""
    return float(n_points) * DRUM_BYTES_PER_POINT


def layers_in_view(frame_shape: tuple[int, int], pixel_size_mm: float, width_mm: float) -> float:
    """Upper bound of the layers (or bins) ``width_mm`` wide across a frame in any direction."""
    rows, cols = frame_shape
    return math.hypot(rows, cols) * pixel_size_mm / width_mm + 2.0


def profile_bytes(frame_shape: tuple[int, int], pixel_size_mm: float, layer_mm: float, diameter_mm: float) -> dict:
    """Memory of a slice profile, per key: the layers (``profile.layer_mm``) and the free surface's
    density bins, d/8 wide (``beads.diameter_mm``).  Returns ``{key: (value, bytes)}``, the bead
    diameter first (the layer width defaults to it: a tiny diameter is named as such)."""
    return {
        "beads.diameter_mm": (diameter_mm, layers_in_view(frame_shape, pixel_size_mm, diameter_mm / 8) * LAYER_BYTES),
        "profile.layer_mm": (layer_mm, layers_in_view(frame_shape, pixel_size_mm, layer_mm) * LAYER_BYTES),
    }


def check_profile(frame_shape: tuple[int, int], pixel_size_mm: float, layer_mm: float, diameter_mm: float) -> None:
    """Refuse a layer width or bead diameter whose profile arrays exceed the budget (one line)."""
    for key, (value, nbytes) in profile_bytes(frame_shape, pixel_size_mm, layer_mm, diameter_mm).items():
        check_budget(key, value, nbytes)


def histogram_scale(frame_shape: tuple[int, int], budget: float = HISTOGRAM_BUDGET_BYTES) -> float:
    """Cells per pixel of the bead-centre histogram of frames of ``frame_shape``: 4 (the default
    resolution), or the largest power of two below it whose float32 cells fit ``budget``.

    Examples
    --------
    >>> histogram_scale((234, 480))
    4.0
    >>> histogram_scale((20000, 20000))
    0.25
    """
    rows, cols = frame_shape
    scale = float(HISTOGRAM_CELLS_PER_PX)
    while scale > 2.0 ** -12 and math.ceil(rows * scale) * math.ceil(cols * scale) * 4 > budget:
        scale /= 2
    return scale
