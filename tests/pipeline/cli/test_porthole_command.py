"""Tests of pipeline/cli/porthole_command.py: ``drumflow porthole``."""
from __future__ import annotations

import re

import h5py
import numpy as np
import pytest

from closures import porthole as ph
from pipeline.store.porthole_curve import read_curve
from pipeline.cli.main import main


@pytest.fixture(scope="module")
def run_out(tmp_path_factory):
    """One run with --out, shared by the tests that read its output."""
    out = tmp_path_factory.mktemp("porthole") / "k.h5"
    return out


def test_porthole_prints_the_table_and_writes_the_curve(run_out, capsys):
    assert main(["porthole", "--bead-diameter", "3", "--gap", "7", "--seed", "2", "--out", str(run_out)]) == 0
    text = capsys.readouterr().out
    rows = [tuple(map(float, line.split())) for line in text.splitlines()
            if re.fullmatch(r"\s*(\d+\.\d+\s+){3}\d+\.\d+\s*", line)]
    assert len(rows) >= 15
    table = np.array(rows)
    np.testing.assert_allclose(table[:, 2], table[:, 0] / table[:, 1], rtol=2e-3)  # k = rho_real / rho_view
    quoted = re.search(r"k = (\d+\.\d+) \+/- (\d+\.\d+)", text)
    k, ci = float(quoted.group(1)), float(quoted.group(2))
    assert abs(k / ph.PAPER_K - 1) < 0.10 and 0 < ci < 0.05

    with h5py.File(run_out) as f:
        g = f["porthole"]
        for name in ("rho_real", "rho_view", "k", "k_ci95"):
            assert g[name].attrs["units"] == "1"
            np.testing.assert_allclose(g[name][()], table[:, ["rho_real", "rho_view", "k", "k_ci95"].index(name)],
                                       atol=6e-4)
        assert g.attrs["d_mm"] == 3.0 and g.attrs["gap_mm"] == 7.0
        assert g.attrs["k"] == pytest.approx(k, abs=6e-4) and g.attrs["k_ci95"] == pytest.approx(ci, abs=6e-4)
        assert f.attrs["products"] == "porthole"
        rho_fit_min = float(g.attrs["rho_fit_min"])
    assert rho_fit_min <= 0.5  # the paper's range, or the densest packing if it falls short of 0.5
    assert ph.fit_k(read_curve(run_out), rho_fit_min, 0.57)[0] == pytest.approx(k, abs=6e-4)


def test_porthole_refuses_to_overwrite_without_force(run_out, capsys):
    assert run_out.exists()
    before = run_out.read_bytes()
    assert main(["porthole", "--bead-diameter", "3", "--gap", "7", "--out", str(run_out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert run_out.read_bytes() == before
    assert main(["porthole", "--bead-diameter", "3", "--gap", "7", "--seed", "5", "--out", str(run_out),
                 "--force", "-q"]) == 0
    assert run_out.read_bytes() != before


@pytest.mark.parametrize("argv,needle", [
    (["--bead-diameter", "3", "--gap", "2.5"], "gap"),
    (["--bead-diameter", "0", "--gap", "7"], "diameter"),
    (["--bead-diameter", "3", "--gap", "7", "--fit-range", "0.6", "0.5"], "--fit-range"),
])
def test_porthole_bad_input_exits_2_with_one_line_and_no_file(tmp_path, capsys, argv, needle):
    out = tmp_path / "k.h5"
    assert main(["porthole", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.iterdir())
