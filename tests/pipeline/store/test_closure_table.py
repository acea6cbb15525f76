"""The closure table's file: NAME_sys read from each run, combined, written and read back.

Truth: slice outputs written here by hand with known gamma_dot_per_s, its _ci95 and _sys; the
combined systematic is the runs' NAME_sys weighted as the values (inverse variance), by hand.
"""
from __future__ import annotations

import h5py
import pytest

from pipeline.cli.main import main as cli
from pipeline.store.closure_table import closure_table, read_closure_attrs
from pipeline.store.results import load_results
from pipeline.store.writer import atomic_h5, write_fitted, write_root_attrs


def write_slice_output(path, gamma: float, gamma_ci: float, gamma_sys: float | None, lam_sys: float | None):
    """A minimal slice output: the root attributes and the /slice attributes the table reads."""
    config = "[drum]\nomega_rpm = 2.0\n"
    with atomic_h5(path) as f:
        write_root_attrs(f, config_text=config, config_hash="0" * 16, source="hand", products=["slice"])
        s = f.create_group("slice")
        s.attrs["theta_deg"], s.attrs["theta_deg_ci95"] = 30.0, 0.1
        write_fitted(s, "R_mm", 12.0, 0.2, 0.3)
        write_fitted(s, "gamma_dot_per_s", gamma, gamma_ci, gamma_sys)
        write_fitted(s, "lambda_creep_mm", 7.6, 0.5, lam_sys)
    return path


def test_systematics_are_read_combined_written_and_read_back(tmp_path):
    runs = [write_slice_output(tmp_path / "a.h5", 34.0, 1.0, 0.5, 0.2),
            write_slice_output(tmp_path / "b.h5", 35.0, 2.0, 1.0, None),   # an output without lambda's _sys
            write_slice_output(tmp_path / "old.h5", 34.5, 1.0, None, None)]  # an older output: no _sys at all
    t = closure_table(runs)
    # weights 1 : 1/4 over the runs with a gamma_dot_per_s_sys; the old run has none and is left out
    expected = (1 * 0.5 + 0.25 * 1.0) / 1.25
    assert t.scalars["gamma_dot_per_s"].sys == pytest.approx(expected)
    assert t.scalars["lambda_creep_mm"].sys == pytest.approx(0.2)
    assert t.scalars["mu"].sys is None                        # no drum run
    out = tmp_path / "table.h5"
    assert cli(["fit", *map(str, runs), "--out", str(out), "-q"]) == 0
    attrs = read_closure_attrs(out)
    assert attrs["gamma_dot_per_s_sys"] == pytest.approx(expected)
    assert attrs["lambda_creep_mm_sys"] == pytest.approx(0.2)
    assert "mu_sys" not in attrs and "p_a_per_s_sys" not in attrs
    sys = load_results(out).closures.systematics()
    assert sys["gamma_dot_per_s"] == pytest.approx(expected)
    with h5py.File(out, "r") as f:   # the runs' own systematics, in the runs table with their units
        runs_g = f["closures/runs"]
        assert list(runs_g["gamma_dot_per_s_sys"][:2]) == pytest.approx([0.5, 1.0])
        assert runs_g["R_mm_sys"].attrs["units"] == "mm"
    assert "+- 0.6 |" in (tmp_path / "table.md").read_text()  # the printed table's systematic column


def test_a_table_of_runs_without_systematics_has_none(tmp_path):
    runs = [write_slice_output(tmp_path / f"{i}.h5", 34.0 + i, 1.0, None, None) for i in range(2)]
    out = tmp_path / "table.h5"
    assert cli(["fit", *map(str, runs), "--out", str(out), "-q"]) == 0
    attrs = read_closure_attrs(out)
    assert not [k for k in attrs if k.endswith("_sys")]
    assert attrs["gamma_dot_per_s"] == pytest.approx(34.5)
