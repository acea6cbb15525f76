"""The closure table's combining of runs: values, intervals and systematics (closures.table).

Truth: hand-computed inverse-variance weights.  Systematics are correlated between runs, so the
combined NAME_sys is the runs' NAME_sys weighted as the values are and does not shrink with more runs.
"""
from __future__ import annotations

import math

import pytest

from closures.table import RunRecord, build_table, combine, scalar_rows, to_markdown


def slice_row(i: int, gamma: float, gamma_ci: float, gamma_sys: float | None) -> RunRecord:
    row = {"path": f"s{i}.h5", "kind": "slice", "omega_rpm": 2.0, "theta_deg": 30.0 + i, "R_mm": 10.0 + i,
           "R_mm_ci95": 0.2, "gamma_dot_per_s": gamma, "gamma_dot_per_s_ci95": gamma_ci,
           "lambda_creep_mm": 7.6, "lambda_creep_mm_ci95": 0.5}
    if gamma_sys is not None:
        row["gamma_dot_per_s_sys"] = gamma_sys
    return RunRecord(row)


def test_combined_systematic_is_weighted_as_the_values():
    # ci95 0.1 and 0.2: weights 1/0.1^2 : 1/0.2^2 = 4 : 1, so sys = (4 * 0.05 + 1 * 0.10) / 5 = 0.06
    e = combine([1.0, 1.2], [0.1, 0.2], sys=[0.05, 0.10])
    assert e.value == pytest.approx((4 * 1.0 + 1.2) / 5)
    assert e.sys == pytest.approx(0.06)


def test_combined_systematic_does_not_average_down():
    # four runs with the same 0.3 systematic: the interval halves (1/sqrt(4)), the systematic stays 0.3
    one = combine([5.0], [0.4], sys=[0.3])
    four = combine([5.0] * 4, [0.4] * 4, sys=[0.3] * 4)
    assert four.ci95 == pytest.approx(one.ci95 / 2)
    assert four.sys == pytest.approx(0.3) and one.sys == pytest.approx(0.3)


def test_runs_without_a_systematic():
    assert combine([1.0, 1.1], [0.1, 0.1]).sys is None
    assert combine([1.0, 1.1], [0.1, 0.1], sys=[math.nan, math.nan]).sys is None
    # a run without one (an older output) is left out of the mean; the others keep their weights
    assert combine([1.0, 1.1, 1.2], [0.1, 0.1, 0.2], sys=[0.2, math.nan, 0.4]).sys == pytest.approx((4 * 0.2 + 0.4) / 5)


def test_table_carries_the_systematic_into_rows_and_markdown():
    t = build_table([slice_row(0, 34.0, 1.0, 0.5), slice_row(1, 35.0, 2.0, 1.0), slice_row(2, 34.5, 1.0, 0.5)])
    g = t.scalars["gamma_dot_per_s"]
    assert g.sys == pytest.approx((1 * 0.5 + 0.25 * 1.0 + 1 * 0.5) / 2.25)   # weights 1 : 1/4 : 1
    assert t.scalars["lambda_creep_mm"].sys is None                           # no run has lambda_creep_mm_sys
    rows = scalar_rows(t).set_index("name")
    assert rows.loc["gamma_dot_per_s", "sys"] == pytest.approx(g.sys)
    assert math.isnan(rows.loc["lambda_creep_mm", "sys"])
    md = to_markdown(t)
    assert "| systematic |" in md
    assert f"| gamma_dot_per_s | {g.value:.4g} | +- {g.ci95:.2g} | +- {g.sys:.2g} |" in md
    assert "| lambda_creep_mm | 7.6 | +- 0.29 | - |" in md
