"""``drumflow report`` on outputs made here: every figure written, legible, and drawn from the right numbers.

The campaign (module fixture): two rendered slice movies (3 and 6 rpm, 40 and 30 frames) through
``run_scene``; a rendered half-drum movie (straight chord, 3 rpm, p = 14 1/s, 50 frames) through the
drum stage; their closure table (``drumflow fit``); a steady drum solved from that table at 3 rpm
(``drumflow solve``, with /comparison); the plane and heap examples of configs/ made small with
--set; and a porthole curve (``closures.porthole.curve_for(3, 7)`` written as ``drumflow porthole
--out`` does).

Checks: the files exist and load (PNG through matplotlib.image.imread, with a sane size; SVG is
SVG); every axes has x and y labels with units in parentheses and a legend when it shows several
series; report.html embeds each PNG; and the figures' data against known truth: the drum's <v> is
p R with the rendered p (fig. 9), the plane's first snapshot is its analytic initial condition, the
sidewall term and the exchange rate follow the fitted laws in the paper's units (fig. 10).
"""
from __future__ import annotations

import base64
import math
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
from matplotlib.colors import to_rgba
from matplotlib.container import ErrorbarContainer
from matplotlib.image import imread

from pipeline.run.scene_runner import run_scene
from pipeline.cli.main import main as cli
from synthetic import render_movie as render_doc
from pipeline.config.schema import config_hash, dump_toml
from pipeline.errors import InputError
from pipeline.store.writer import atomic_h5, write_root_attrs
from pipeline.report.report_page import HTML_NAME, build_report, force_points, load_runs, plan_figures
from pipeline.config.scene import load_scene
from synthetic.drum_movie import render as render_drum

CONFIGS = Path(__file__).resolve().parents[3] / "configs"
SLICE = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
         "beads": {"diameter_mm": 3.0}, "drum": {"gap_mm": 7.0}}
P_RENDER, GAMMA_DOT = 14.0, 34.0  # the drum renderer's p and the scene's gamma_dot (1/s)
STEADY = """
[solver]
problem = "drum-steady"
[drum]
diameter_mm = 450.0
omega_rpm = 3.0
fill = 0.5
n_points = 301
[closure]
from = "table.h5"
"""
FULL = {"fig4_velocity_slice3", "fig4_density_slice3", "fig4_velocity_slice6", "fig4_density_slice6",
        "fig5_collapse", "fig8_profiles_drum3", "fig9_drum3", "fig10_force", "fig11_porthole", "gamma_dot_table",
        "comparison_steady", "steady_steady", "snapshots_plane", "spacetime_plane", "snapshots_heap",
        "spacetime_heap", "fig3_velocity_field_slice3", "fig3_velocity_field_slice6", "fig7_processing_drum3",
        "model_angles"}
UNITS = re.compile(r"\(.+\)")


def make_slice(root: Path, omega: float, R_mm: float, n_frames: int, seed: int) -> Path:
    doc = {**{k: dict(v) for k, v in SLICE.items()},
           "render": {"seed": seed, "n_frames": n_frames, "R_mm": R_mm}}
    doc["drum"]["omega_rpm"] = omega
    out = root / f"slice{omega:g}.h5"
    run_scene(load_scene(render_doc(doc, root / f"movie{omega:g}")), out)
    return out


def make_drum(root: Path) -> Path:
    movie = root / "drum_movie"
    render_drum({"scene": {"kind": "drum", "fps": 250.0, "pixel_size_mm": 0.468}, "beads": {"diameter_mm": 3.0},
                 "drum": {"diameter_mm": 450.0, "omega_rpm": 3.0},
                 "render": {"n_frames": 50, "p_per_s": P_RENDER}}, movie)
    out = root / "drum3.h5"
    run_scene(load_scene(movie / "scene.toml", ["interfaces.bursts=2", "closure.n_boot=200"]), out)
    return out


def make_porthole(root: Path) -> Path:
    """A porthole output as ``drumflow porthole --bead-diameter 3 --gap 7 --out`` writes it."""
    from closures.porthole import curve_for
    from pipeline.store.porthole_curve import write_curve

    curve = curve_for(3.0, 7.0)
    params = {"porthole": {"bead_diameter_mm": 3.0, "gap_mm": 7.0, "seed": 0, "method": "removal"}}
    out = root / "porthole.h5"
    with atomic_h5(out) as f:
        write_root_attrs(f, config_text=dump_toml(params), config_hash=config_hash(params), source="simulation",
                         products=["porthole"])
        write_curve(f.create_group("porthole"), curve, (min(0.5, float(curve.rho_real.max())), 0.57))
    return out


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("report")
    files = {"slice3": make_slice(root, 3.0, 10.0, 40, 7), "slice6": make_slice(root, 6.0, 14.0, 30, 8),
             "drum3": make_drum(root)}
    files["table"] = root / "table.h5"
    assert cli(["fit", str(files["slice3"]), str(files["slice6"]), str(files["drum3"]), "--out",
                str(files["table"]), "-q"]) == 0
    (root / "steady.toml").write_text(STEADY)
    files["steady"] = root / "steady.h5"
    assert cli(["solve", str(root / "steady.toml"), "-q"]) == 0
    files["plane"] = root / "plane.h5"
    assert cli(["solve", str(CONFIGS / "solve-plane.toml"), "--out", str(files["plane"]), "-q",
                "--set", "solver.cells=100", "--set", "solver.t_end_s=0.5"]) == 0
    files["heap"] = root / "heap.h5"
    assert cli(["solve", str(CONFIGS / "solve-heap.toml"), "--out", str(files["heap"]), "-q",
                "--set", "solver.cells=100", "--set", "solver.t_end_s=1.0"]) == 0
    files["porthole"] = make_porthole(root)
    return files


@pytest.fixture(scope="module")
def report(campaign, tmp_path_factory) -> tuple[Path, list[Path]]:
    out = tmp_path_factory.mktemp("full") / "report"
    return out, build_report(list(campaign.values()), out)


# --------------------------------------------------------------------------------------------
# helpers: what a legible figure is


def data_series(ax) -> list:
    """The data an axes shows: error-bar sets and lines of >= 2 points that are not constant reference lines."""
    in_bars = {id(a) for c in ax.containers for a in c.get_children()}
    series = [c for c in ax.containers if isinstance(c, ErrorbarContainer)]
    for line in ax.get_lines():
        x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
        if id(line) in in_bars or x.size < 2:
            continue
        reference = line.get_label().startswith("_") and (np.ptp(x) == 0 or np.ptp(y) == 0)
        if not reference:
            series.append(line)
    return series


def colour_of(artist) -> tuple:
    line = artist.lines[0] if isinstance(artist, ErrorbarContainer) else artist
    return to_rgba(line.get_color())


def assert_legible(fig, name: str) -> None:
    """Titles, x and y labels with units in parentheses, and a legend naming the series where there are several."""
    title = (fig._suptitle.get_text() if fig._suptitle else "") + " ".join(ax.get_title() for ax in fig.axes)
    assert title.strip(), f"{name}: no title"
    for ax in fig.axes:
        if ax.get_label() == "<colorbar>":
            assert UNITS.search(ax.get_ylabel() + ax.get_xlabel()), f"{name}: colorbar without units"
            continue
        for sub in [ax, *ax.child_axes]:  # insets are child axes
            assert UNITS.search(sub.get_xlabel()), f"{name}: x label {sub.get_xlabel()!r} has no (units)"
            assert UNITS.search(sub.get_ylabel()), f"{name}: y label {sub.get_ylabel()!r} has no (units)"
        series = data_series(ax)
        if len(series) < 2:
            continue
        legend = ax.get_legend()
        assert legend is not None and len(legend.get_texts()) >= 2, f"{name}: {len(series)} series, no legend"
        named = {colour_of(s) for s in series if not s.get_label().startswith("_")}
        for s in series:  # an unnamed series continues a named one (same colour), e.g. more slope bins
            assert not s.get_label().startswith("_") or colour_of(s) in named, f"{name}: unnamed series"


def figure_of(runs, name: str):
    spec = next(s for s in plan_figures(runs) if s.name == name)
    return spec.draw()


# --------------------------------------------------------------------------------------------
# the tests


def test_every_figure_is_written_and_loads(report):
    out, written = report
    assert {p.stem for p in written if p.suffix == ".png"} == FULL
    assert written[-1] == out / HTML_NAME and len(written) == 2 * len(FULL) + 1
    for name in FULL:
        img = imread(out / f"{name}.png")
        assert img.ndim == 3 and img.shape[2] in (3, 4), name
        assert 400 <= img.shape[0] <= 2000 and 500 <= img.shape[1] <= 3000, (name, img.shape)
        assert img.std() > 0.05, f"{name}: blank image"
        svg = (out / f"{name}.svg").read_text()
        assert "<svg" in svg[:1000] and "</svg>" in svg[-100:], name
    assert not list(out.glob(".*tmp*"))


def test_html_embeds_every_figure_and_the_tables(report, campaign):
    out, _ = report
    page = (out / HTML_NAME).read_text()
    embedded = re.findall(r'<img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert len(embedded) == len(FULL)
    first = re.search(r'<figure id="fig4_velocity_slice3"><img src="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert base64.b64decode(first.group(1)) == (out / "fig4_velocity_slice3.png").read_bytes()
    assert not re.search(r'(src|href)="(?!data:)', page), "the page must not refer to other files"
    with h5py.File(campaign["table"], "r") as f:
        p_a = float(f["closures"].attrs["p_a_per_s"])
    with h5py.File(campaign["slice3"], "r") as f:
        g = float(f["slice"].attrs["gamma_dot_per_s"])
    assert f"{p_a:.4g}" in page and f"{g:.4g}" in page      # the closure table and the slice's fit
    for heading in ("Closure tables", "Slices", "Drum runs", "Solver runs", "Porthole curves"):
        assert f"<h2>{heading}</h2>" in page
    assert "read from porthole.h5" in page and "computed here" not in page


def test_figures_are_legible(campaign):
    runs = load_runs(list(campaign.values()))
    specs = plan_figures(runs)
    assert {s.name for s in specs} == FULL
    for spec in specs:
        assert_legible(spec.draw(), spec.name)


def test_drum_figures_carry_the_rendered_physics(campaign):
    runs = load_runs([campaign["drum3"]])
    # fig. 9: the movie was rendered with q = p R^2, so <v> = q/R = (2p/gamma_dot) (gamma_dot R/2)
    ax = figure_of(runs, "fig9_drum3").axes[0]
    x, y = ax.lines[0].get_xydata().T
    assert x.size > 20
    assert np.median(y / x) == pytest.approx(2 * P_RENDER / GAMMA_DOT, rel=0.1)
    # fig. 10: the points follow the laws fitted on them, in the same units (eta per m, R in mm)
    (run,) = runs
    cl = run.results.closures
    pts = force_points(run)
    R, F_B = pts["R_mm"], pts["F_Bfr_per_rho_mm2_per_s2"]
    law = -(cl.eta_per_m / 1000.0) * cl.gamma_dot_per_s ** 2 * R ** 3 / 3.0
    assert math.sqrt(np.mean((F_B - law) ** 2)) < 0.15 * np.abs(F_B).max()
    f = cl.F1F2.iloc[0]
    gamma = pts["Gamma_mm_per_s"]
    assert math.sqrt(np.mean((gamma - (f.F1_mm_per_s - f.F2_per_mm_per_s * R ** 2)) ** 2)) < 0.15 * f.F1_mm_per_s
    # the figure plots exactly these points
    left, right = figure_of(runs, "fig10_force").axes[:2]
    np.testing.assert_allclose(left.lines[0].get_xydata(), np.c_[R, gamma])
    np.testing.assert_allclose(right.lines[0].get_xydata(), np.c_[R, F_B])


def test_solver_figures_against_the_solution(campaign):
    runs = load_runs([campaign["plane"], campaign["steady"], campaign["drum3"]])
    # the first snapshot is the config's initial condition: 5 mm + a 2 mm Gaussian bump (periodic, 500 mm)
    x, R0 = figure_of(runs, "snapshots_plane").axes[0].lines[0].get_xydata().T
    np.testing.assert_allclose(x, (np.arange(100) + 0.5) * 5.0)
    bump = sum(2.0 * np.exp(-0.5 * ((x - 250.0 + k * 500.0) / 50.0) ** 2) for k in (-1, 0, 1))
    np.testing.assert_allclose(R0, 5.0 + bump, atol=1e-9)
    fig = figure_of(runs, "spacetime_plane")
    (image,) = fig.axes[0].get_images()
    np.testing.assert_allclose(image.get_extent(), (0.0, 500.0, 0.0, 0.5))
    assert image.get_array().shape == (51, 100)
    # the steady drum predicted at 3 rpm, against the drum run at 3 rpm (centre and profile from /drum)
    steady = next(r for r in runs if r.label == "steady")
    panel_R = figure_of(runs, "steady_steady").axes[1]
    labels = [line.get_label() for line in panel_R.lines]
    assert labels == ["R(x) predicted", "R(x) measured, drum3"]
    np.testing.assert_allclose(panel_R.lines[0].get_ydata(), steady.results.drum.profile.R_mm)
    comparison = steady.results.extra["comparison"]
    pred = figure_of(runs, "comparison_steady").axes[0].lines[0].get_ydata()
    np.testing.assert_allclose(pred, comparison.sort_values("omega_rpm").theta_centre_predicted_deg)


def test_porthole_is_computed_when_only_slices_are_given(campaign, tmp_path, capsys):
    out = tmp_path / "slices"
    assert cli(["report", str(campaign["slice3"]), str(campaign["slice6"]), "--out", str(out)]) == 0
    assert "report.html" in capsys.readouterr().out
    names = {p.stem for p in out.glob("*.png")}
    assert names == {"fig4_velocity_slice3", "fig4_density_slice3", "fig4_velocity_slice6", "fig4_density_slice6",
                     "fig5_collapse", "fig11_porthole", "fig3_velocity_field_slice3", "fig3_velocity_field_slice6",
                     "model_angles"}
    page = (out / HTML_NAME).read_text()
    assert "curve_for(3, 7)" in page and page.count("data:image/png;base64,") == len(names)
    # fig. 5: each profile is moved up by its fitted R, so the interfaces meet at z + R = 0
    runs = load_runs([campaign["slice3"], campaign["slice6"]])
    a, b = figure_of(runs, "fig5_collapse").axes[:2]
    for run, bars_a, bars_b in zip(runs, a.containers, b.containers):
        shift = bars_b.lines[0].get_ydata() - bars_a.lines[0].get_ydata()
        np.testing.assert_allclose(shift, run.results.slice.R_mm)
    # an existing report is refused without --force and rewritten with it
    before = (out / HTML_NAME).stat().st_mtime_ns
    assert cli(["report", str(campaign["slice3"]), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--force" in err and (out / HTML_NAME).stat().st_mtime_ns == before
    assert cli(["report", str(campaign["slice3"]), "--out", str(out), "--force", "-q"]) == 0
    assert (out / HTML_NAME).read_text().count("data:image/png;base64,") == 5  # figs. 3, 4 x 2, 11, the angles


@pytest.mark.parametrize("case, message", [
    ("missing", "not found"), ("text", "not an HDF5 file"), ("foreign", "not a drumflow output"),
    ("empty", "nothing to report"), ("dir_is_file", "not a directory"),
])
def test_bad_input_is_one_line_and_status_2(case, message, campaign, tmp_path, capsys):
    bad = tmp_path / "bad.h5"
    out = tmp_path / "out"
    if case == "text":
        bad.write_text("not hdf5")
    elif case == "foreign":
        with h5py.File(bad, "w") as f:
            f["x"] = np.arange(3)
    elif case == "empty":
        with atomic_h5(bad) as f:
            write_root_attrs(f, config_text="", config_hash="0", source="", products=[])
    elif case == "dir_is_file":
        bad = campaign["slice3"]
        out.write_text("a file")
    assert cli(["report", str(campaign["slice3"]), str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err
    assert case == "dir_is_file" or not out.exists()  # nothing drawn before the inputs are checked
    with pytest.raises(InputError, match=message):
        build_report([campaign["slice3"], bad], out)


def test_a_drum_run_without_gamma_dot_is_reported(campaign, tmp_path, capsys):
    # the campaign's drum movie run without closure.gamma_dot_per_s: p only (mu, eta absent,
    # /closures attr needs_gamma_dot); figs. 9 and 10 need gamma_dot and are left out, and the
    # page says so in one line; the drum table shows p with its systematic
    from pipeline.config.schema import read_toml

    movie = campaign["drum3"].parent / "drum_movie"
    doc = read_toml(movie / "scene.toml")
    doc.pop("closure")
    (movie / "scene_no_gamma_dot.toml").write_text(dump_toml(doc))
    run = tmp_path / "nog.h5"
    run_scene(load_scene(movie / "scene_no_gamma_dot.toml", ["interfaces.bursts=2", "closure.n_boot=200"]), run)
    with h5py.File(run, "r") as f:
        a = dict(f["closures"].attrs)
    assert "needs_gamma_dot" in a and "mu" not in a and "p_a_per_s_sys" in a
    out = tmp_path / "report"
    assert cli(["report", str(run), "--out", str(out), "-q"]) == 0
    assert "Traceback" not in capsys.readouterr().err
    assert sorted(p.stem for p in out.glob("*.png")) == ["fig7_processing_nog", "fig8_profiles_nog", "model_angles"]
    page = (out / HTML_NAME).read_text()
    assert page.count("need the shear rate") == 1 and "figs. 9 and 10 need it too" in page
    assert f"{a['p_a_per_s']:.4g} ± {a['p_a_per_s_ci95']:.2g} (stat) ± {a['p_a_per_s_sys']:.2g} (sys)" in page
    # the same run in a closure table: p with the run's own systematic (one run), mu not measured
    table = tmp_path / "table.h5"
    assert cli(["fit", str(run), "--out", str(table), "-q"]) == 0
    with h5py.File(table, "r") as f:
        c = f["closures"].attrs
        assert c["p_a_per_s_sys"] == pytest.approx(a["p_a_per_s_sys"])
        assert c["mu_n_runs"] == 0 and "mu_sys" not in c
    build_report([table], tmp_path / "table_report")
    html_text = (tmp_path / "table_report" / HTML_NAME).read_text()
    assert "<th>systematic</th>" in html_text and f"{a['p_a_per_s_sys']:.2g}" in html_text
