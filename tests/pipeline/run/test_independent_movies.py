"""The slice and drum stages on movies made independently of our renderer (synthetic/independent.py)."""
import pytest

from pipeline.run.scene_runner import run_scene
from pipeline.config.scene import load_scene
import pipeline
from synthetic import independent as ind


pytestmark = pytest.mark.slow  # each movie is rendered and analysed end to end

SLICE_MOVIES = {
    "35deg-right": dict(seed=0, n_frames=200),
    "42deg-left-R15": dict(seed=2, n_frames=200, theta_deg=42.0, R_mm=15.0, flow_direction=-1),
}


@pytest.fixture(scope="module", params=list(SLICE_MOVIES))
def slice_score(request, tmp_path_factory):
    root = tmp_path_factory.mktemp("independent")
    movie = ind.render_independent_slice(root / "slice", **SLICE_MOVIES[request.param])
    run_scene(load_scene(movie / "scene.toml"), root / "slice.h5")
    return ind.score_slice_run(pipeline.load_results(root / "slice.h5"), movie / "truth.h5")


def test_slice_on_an_independent_movie(slice_score):
    s = slice_score
    assert s["found"] >= 0.99 and s["found_clean"] >= 0.999
    assert s["centroid_rms_px"] <= 0.03
    assert abs(s["theta_error_deg"]) < 0.2
    assert abs(s["gamma_dot_rel_error"]) < 0.02
    assert abs(s["R_error_mm"]) < 0.5           # issue bound 1 mm; measured 0.10-0.19
    assert abs(s["lambda_rel_error"]) < 0.15     # issue bound 25 %; measured within 5 %
    assert s["vx_rms_layer_mm_per_s"] < 10.0     # issue bound 15 mm/s; measured 3.3-5.9
