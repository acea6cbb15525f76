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
