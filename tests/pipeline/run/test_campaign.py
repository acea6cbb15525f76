"""A rendered campaign (slice and half-drum movies at several Omega) through batch, fit and solve:
identical results sequentially, on processes and on dask; the fit recovers the rendered closure."""
import h5py
import numpy as np
import pytest

from pipeline.run.campaign import jobs_from, run_batch
from synthetic import TRUE_CLOSURE, campaign_docs
from synthetic import render_movie as render_doc


RPM = (3.0, 6.0)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    root = tmp_path_factory.mktemp("campaign")
    lines = []
    for omega in RPM:
        sdoc, ddoc = campaign_docs(omega)
        sdoc["render"]["n_frames"] = 120
        ddoc["render"]["n_frames"] = 150
        ddoc["interfaces"]["bursts"] = 6
        tag = f"{omega:g}rpm"
        s = render_doc(sdoc, root / f"slice_{tag}")
        d = render_doc(ddoc, root / f"drum_{tag}")
        lines += [f'[[scenes]]\nconfig = "{s.relative_to(root)}"\nname = "slice_{tag}"\n',
                  f'[[scenes]]\nconfig = "{d.relative_to(root)}"\nname = "drum_{tag}"\n']
    path = root / "campaign.toml"
    path.write_text("".join(lines))
    return path


def fingerprint(path):
    """The fitted numbers of an output (everything but times and dates)."""
    with h5py.File(path) as f:
        group = f["slice"] if "slice" in f else f["closures"]
        attrs = {k: v for k, v in group.attrs.items() if isinstance(v, (float, np.floating, int, np.integer))}
        data = f["slice/profile/vx_mm_per_s"][:] if "slice" in f else f["interfaces/H_mm"][:]
    return attrs, data


@pytest.mark.slow  # a campaign run three ways: in sequence, on processes, on a local dask cluster
def test_sequential_processes_and_dask_agree(campaign, tmp_path, dask_cluster):
    runs = {}
    runs["seq"] = run_batch(jobs_from([campaign], tmp_path / "seq"))
    runs["proc"] = run_batch(jobs_from([campaign], tmp_path / "proc"), workers=2)
    runs["dask"] = run_batch(jobs_from([campaign], tmp_path / "dask"), scheduler=dask_cluster(workers=2).address)
    for mode, outcomes in runs.items():
        assert [o.status for o in outcomes] == ["done"] * 4, (mode, outcomes)
    for o in runs["seq"]:
        name = o.out.split("/")[-1]
        a, da = fingerprint(tmp_path / "seq" / name)
        for mode in ("proc", "dask"):
            b, db = fingerprint(tmp_path / mode / name)
            assert a.keys() == b.keys() and np.array_equal(da, db, equal_nan=True), (mode, name)
            assert np.array_equal([a[k] for k in a], [b[k] for k in a], equal_nan=True), (mode, name)


def test_fit_recovers_the_rendered_closure(campaign, tmp_path):
    from pipeline.store.closure_table import closure_table

    outcomes = run_batch(jobs_from([campaign], tmp_path / "out"))
    table = closure_table([o.out for o in outcomes])
    s = table.scalars
    g = s["gamma_dot_per_s"]
    assert abs(g.value - TRUE_CLOSURE["gamma_dot_per_s"]) <= max(g.ci95, 0.01 * g.value)
    assert table.gamma_dot_independent in ("yes", "undetermined")
    # the drum's interface reads a little high (beads just above it barely move): p within 10 %
    assert abs(s["p_a_per_s"].value / TRUE_CLOSURE["p_per_s"] - 1) < 0.10
    # the drums are steady states of the dynamic equations: their closure is eq. 14's (mu, eta_per_m);
    # the drum stage reads mu ~8 % low, which its systematic covers
    mu = s["mu"]
    assert abs(mu.value - TRUE_CLOSURE["mu"]) <= mu.ci95 + mu.sys
    assert abs(s["eta_per_m"].value / TRUE_CLOSURE["eta_per_m"] - 1) < 0.25
    # rendered with scenario (a): never (b); two short (150-frame) movies may leave it undecided,
    # and then their residuals are equal within their noise
    drums = table.runs[table.runs.kind == "drum"]
    assert table.best in ("a", "undecided") and "b" not in set(drums.best)
    assert np.nansum(drums.rms_a_mm ** 2) < 1.1 * np.nansum(drums.rms_b_mm ** 2)
