"""``drumflow bench --quick`` (pipeline/cli/bench/__main__.py): the table is well formed (not its timings)."""
from __future__ import annotations

import csv
import math

import pytest

from pipeline.cli.bench.__main__ import BENCHES, run
from pipeline.cli.bench.pareto import COLUMNS, mark_pareto


@pytest.mark.slow  # the quick bench but its coverage table (16 movies; tests/pipeline/run/test_uncertainties.py): about a minute
def test_quick_bench_writes_a_well_formed_table(tmp_path, capsys):
    assert run(True, tmp_path, [name for name in BENCHES if name != "coverage"]) == 0
    printed = capsys.readouterr().out
    with open(tmp_path / "bench.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and list(rows[0]) == COLUMNS
    stages = {r["stage"] for r in rows}
    # every benchmark contributed: slice (locate, link, stages), dense and real locate, drum, solver, end to end, memory
    assert {"slice", "slice-loc", "slice-link", "locate-dense", "locate-real", "interfaces", "drum", "solver",
            "end-to-end", "memory"} <= stages
    for r in rows:
        assert r["setting"] and r["default"] in ("True", "False") and r["pareto"] in ("True", "False", "None", "")
        assert math.isnan(float(r["seconds"])) or float(r["seconds"]) >= 0
    # the peer is in the table, and each stage that trades time for error has a Pareto front
    assert any("trackpy" in r["setting"] for r in rows if r["stage"] == "slice-loc")
    for stage in ("slice", "slice-loc", "slice-link", "solver"):
        assert any(r["pareto"] == "True" for r in rows if r["stage"] == stage)
    assert (tmp_path / "bench.png").stat().st_size > 0
    text = (tmp_path / "bench.txt").read_text()
    assert "goals:" in text and "trackpy" in text
    assert "Pareto front" in printed
    assert set(BENCHES) == {"slice", "locate", "drum", "solver", "end-to-end", "memory", "coverage"}


def test_pareto_front_marks_the_settings_no_other_beats():
    rows = [{"stage": "s", "setting": "fast, rough", "seconds": 1.0, "error_name": "e", "error": 0.3},
            {"stage": "s", "setting": "slow, fine", "seconds": 3.0, "error_name": "e", "error": 0.1},
            {"stage": "s", "setting": "slow, rough", "seconds": 3.0, "error_name": "e", "error": 0.3},
            {"stage": "s", "setting": "check", "seconds": 0.1, "error_name": "e", "error": 0.0, "tradeoff": False}]
    front = {r["setting"]: r["pareto"] for r in mark_pareto(rows)}
    assert front == {"fast, rough": True, "slow, fine": True, "slow, rough": False, "check": None}


def test_the_bench_compiles_the_packages_bytecode_first(tmp_path, monkeypatch):
    """Whatever PYTHONDONTWRITEBYTECODE says: the timed runs load modules as a second run does."""
    import importlib.util
    import sys
    from pathlib import Path

    from pipeline.cli.bench.pareto import compile_bytecode

    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    source = Path(importlib.import_module("pipeline.frames.reader").__file__)
    cached = Path(importlib.util.cache_from_source(str(source)))
    cached.unlink(missing_ok=True)
    compile_bytecode()
    assert cached.exists() and cached.stat().st_mtime >= source.stat().st_mtime
