"""Config: the YAML mirrors the dataclass defaults; validation rejects bad values with reasons."""
import math

import pytest

from foci_ros.config import (ConfigError, FociConfig, load_config, parameter_specs,
                             read_parameter_file, render_parameter_file)

from pathlib import Path

YAML = Path(__file__).resolve().parent.parent / "config" / "planner.yaml"


def test_planner_yaml_equals_the_defaults():
    assert YAML.read_text() == render_parameter_file(), "config/planner.yaml is stale: run `foci config`"


def test_parameter_reference_equals_the_defaults():
    from foci_ros.config import parameter_specs, render_markdown
    md = YAML.parent.parent / "docs" / "parameters.md"
    assert md.read_text() == render_markdown(), "docs/parameters.md is stale: run `foci config --markdown`"
    for name in parameter_specs():  # every parameter has its row
        assert f"| `{name}` |" in md.read_text(), name
    assert load_config(YAML) == FociConfig()
    flat = read_parameter_file(YAML)
    assert set(flat) == set(parameter_specs())


def test_every_parameter_has_a_description_and_numbers_a_range():
    for name, spec in parameter_specs().items():
        assert spec.description, name
        if spec.type in (int, float):
            assert spec.lo is not None and spec.hi is not None, name
            assert spec.lo <= spec.default <= spec.hi, name


@pytest.mark.parametrize("name, value, match", [
    ("limits.max_velocity", -1.0, "below the minimum"),
    ("limits.max_velocity", math.nan, "finite"),
    ("ipopt.max_iter", 2.5, "integer"),
    ("collision.device", "tpu", "one of"),
    ("robot.legged", "yes", "true/false"),
    ("scene.transform", [1.0, 2.0], "16 numbers"),
    ("nope.nothing", 1, "unknown"),
])
def test_invalid_values_are_rejected_with_the_reason(name, value, match):
    cfg = FociConfig()
    with pytest.raises(ConfigError, match=match):
        cfg.updated({name: value})
    assert cfg == FociConfig()  # unchanged


def test_overrides_and_file_values(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("/**:\n  ros__parameters:\n    limits:\n      max_velocity: 0.5\n"
                 "planner:\n  ros__parameters:\n    weights: {jerk: 0.2}\n    node: {global_frame: odom}\n")
    cfg = load_config(p, {"weights.goal": 3})
    assert cfg.limits.max_velocity == 0.5 and cfg.weights.jerk == 0.2 and cfg.weights.goal == 3.0
    assert cfg.node.global_frame == "odom"
    bad = tmp_path / "bad.yaml"
    bad.write_text("planner: [1, 2]\n")
    with pytest.raises(ConfigError, match="ros__parameters"):
        load_config(bad)


def test_readme_links_the_parameter_reference_and_the_two_commands():
    readme = (YAML.parent.parent / "README.md").read_text()
    assert "docs/parameters.md" in readme
    assert "make demo" in readme and "make test" in readme
