"""Config validation names the key; --set overrides take TOML values."""
import pytest

from pipeline.config.schema import apply_overrides, config_hash, dump_toml, parse_override
from pipeline.errors import ConfigError
from pipeline.config.scene import load_scene, scene_from_doc

BASE = {"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227}, "beads": {"diameter_mm": 3.0}}


def doc_with(**changes):
    doc = {k: dict(v) for k, v in BASE.items()}
    for key, value in changes.items():
        table, name = key.split("__")
        doc.setdefault(table, {})[name] = value
    return doc


@pytest.mark.parametrize("changes, message", [
    ({"scene__fps": -1.0}, "scene.fps = -1.0 is out of range"),
    ({"scene__fps": "fast"}, "scene.fps must be number"),
    ({"scene__colour": 1}, "unknown key scene.colour"),
    ({"scene__kind": "heap"}, "scene.kind = 'heap' is not one of"),
    ({"beads__porthole_factor": "magic"}, "beads.porthole_factor must be a number or \"auto\""),
    ({"track__min_length": 20}, "track.min_length must not exceed track.window"),
    ({"binarise__method": "fixed"}, "binarise.threshold is required"),
    ({"drum__centre_px": [1.0]}, "drum.centre_px must be"),
])
def test_bad_values_name_the_key(changes, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        scene_from_doc(doc_with(**changes))


@pytest.mark.parametrize("key", ["beads__porthole_factor", "drum__gap_mm", "binarise__threshold", "locate__noise_px",
                                 "scene__fps", "beads__diameter_mm", "profile__layer_mm"])
@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_every_number_must_be_finite(key, value):
    # NaN and inf compare false against every bound: a key with no upper bound let them through
    table, name = key.split("__")
    with pytest.raises(ConfigError, match=rf"{table}\.{name} = -?(nan|inf) must be a finite number"):
        scene_from_doc(doc_with(**{key: value}))


def test_missing_required_key_and_table():
    doc = doc_with()
    del doc["scene"]["pixel_size_mm"]
    with pytest.raises(ConfigError, match="missing required key scene.pixel_size_mm"):
        scene_from_doc(doc)
    with pytest.raises(ConfigError, match=r"missing table \[beads\]"):
        scene_from_doc({"scene": BASE["scene"]})
    with pytest.raises(ConfigError, match=r"unknown table \[bogus\]"):
        scene_from_doc(dict(BASE, bogus={}))


def test_overrides_and_round_trip(tmp_path):
    assert parse_override("beads.diameter_mm=2.5") == (["beads", "diameter_mm"], 2.5)
    assert parse_override("scene.frames=movie")[1] == "movie"  # bare strings are accepted
    doc = apply_overrides(BASE, ["beads.diameter_mm=2.5", "drum.centre_px=[10, -5.5]"])
    assert doc["beads"]["diameter_mm"] == 2.5 and BASE["beads"]["diameter_mm"] == 3.0
    path = tmp_path / "s.toml"
    path.write_text(dump_toml(doc))
    scene = load_scene(path, ["scene.fps=500"])
    assert scene.scene.fps == 500.0 and scene.drum.centre_px == (10.0, -5.5)
    assert scene.frames_path == tmp_path / "frames"
    assert config_hash(doc) == config_hash(dict(reversed(list(doc.items()))))
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        parse_override("nonsense")


@pytest.mark.parametrize("key, value", [
    ("beads__diameter_mm", 1e300), ("locate__size_px", 1e300), ("profile__frame_fraction", 1e-300),
    ("binarise__background_px", 2 ** 63 - 1), ("track__window", 10 ** 27), ("scene__fps", 1e300),
    ("profile__layer_mm", 1e300), ("drum__omega_rpm", -1e300), ("interfaces__burst_frames", 10 ** 9),
    ("closure__n_boot", 10 ** 12),
])
def test_every_number_has_an_upper_limit(key, value):
    # a finite but absurd value (1e300 px, 2^63 - 1 px) would overflow an allocation or an int cast
    table, name = key.split("__")
    with pytest.raises(ConfigError, match=rf"{table}\.{name} = \S+ is out of range"):
        scene_from_doc(doc_with(**{key: value}))


@pytest.mark.parametrize("key, value", [("gamma_dot_per_s", 1e300), ("mu", 1e300), ("eta_per_m", 1e300)])
def test_closure_parameters_have_upper_limits_in_configs(key, value):
    from pipeline.config.closure import make_model

    with pytest.raises(ConfigError, match=rf"closure\.{key} = \S+ is out of range \(must be <="):
        make_model("bonamy", {key: value})
    make_model("bonamy", {key: 1.0})


def test_an_integer_beyond_64_bits_is_refused_naming_the_key():
    with pytest.raises(ConfigError, match=r"track\.window = 1{400}0* is out of range"):
        scene_from_doc(doc_with(track__window=int("1" * 400)))
