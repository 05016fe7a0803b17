"""The parameter table: parameter files as PyYAML reads them, and the mapping into the configs."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import pytest

from biomech_ekf.errors import ConfigError
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline.parameters import (
    PARAMETERS,
    PASSED_TO_CONFIG,
    check_values,
    pipeline_config,
    read_parameter_file,
)


def _file(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "params.yaml"
    path.write_text("fusion_node:\n  ros__parameters:\n" + body, encoding="utf-8")
    return path


def test_exponent_floats_that_pyyaml_reads_as_strings_are_accepted(tmp_path: Path) -> None:
    path = _file(
        tmp_path,
        "    process_noise:\n      root_translation: 1e5\n      root_rotation: 3.0E4\n"
        "    noise:\n      marker_std_m: 2e-3\n",
    )
    raw = read_parameter_file(path)
    assert raw["process_noise.root_translation"] == "1e5"  # what PyYAML gives: YAML 1.1 needs a dot
    values = check_values(raw)
    assert values["process_noise.root_translation"] == 1.0e5
    assert values["process_noise.root_rotation"] == 3.0e4
    assert values["noise.marker_std_m"] == 0.002
    config = pipeline_config(values)
    assert config.filter.jerk_psd_root_translation == 1.0e5
    assert config.filter.marker_std_m == 0.002


@pytest.mark.parametrize(
    ("name", "value", "reason"),
    [
        ("process_noise.joint", "fast", "must be a finite number"),
        ("process_noise.joint", "nan", "must be a finite number"),
        ("process_noise.joint", "-1e3", "must be positive"),
        ("gating.relock_frames", "2e1", "must be a finite number"),  # an int parameter stays an int
    ],
)
def test_numbers_in_text_that_are_no_valid_value_are_still_refused(name: str, value: str, reason: str) -> None:
    with pytest.raises(ConfigError, match=reason):
        check_values({name: value})


def test_gyro_gate_is_a_parameter() -> None:
    assert pipeline_config(check_values({})).filter.gate_chi2_gyro == 16.27
    config = pipeline_config(check_values({"gating.gyro_chi2": 11.34, "gating.imu_chi2": 30.0}))
    assert config.filter.gate_chi2_gyro == 11.34
    assert config.filter.gate_chi2_imu == 30.0


def test_marker_robust_scale_takes_its_three_modes_and_refuses_others() -> None:
    assert pipeline_config(check_values({})).filter.gate_marker_robust_scale == "markers_only"
    for mode in ("always", "off"):
        assert (
            pipeline_config(check_values({"gating.marker_robust_scale": mode})).filter.gate_marker_robust_scale == mode
        )
    with pytest.raises(ConfigError, match="use one of markers_only, always, off"):
        pipeline_config(check_values({"gating.marker_robust_scale": "sometimes"}))
    with pytest.raises(ConfigError, match="must be a string"):
        check_values({"gating.marker_robust_scale": True})


def test_the_parameter_defaults_are_the_dataclass_defaults() -> None:
    """Defaults are written once (FilterConfig / PipelineConfig): the table maps onto them."""
    import dataclasses

    from biomech_ekf.estimation.ekf import FilterConfig
    from biomech_ekf.pipeline.parameters import pipeline_config
    from biomech_ekf.pipeline.pipeline import PipelineConfig

    config = pipeline_config(check_values({}))
    assert config.filter == FilterConfig()
    defaults = PipelineConfig()
    for field in dataclasses.fields(PipelineConfig):
        assert getattr(config, field.name) == getattr(defaults, field.name), field.name


def test_every_passed_parameter_is_declared_and_defaults_to_its_config_field() -> None:
    """PASSED_TO_CONFIG names declared parameters and real fields, whose defaults they share."""
    declared = {p.name: p for p in PARAMETERS}
    for name, (config, field) in PASSED_TO_CONFIG.items():
        assert name in declared, name
        defaults = {f.name: f.default for f in fields(config)}
        assert field in defaults, (name, config.__name__, field)
        assert declared[name].default == defaults[field], (name, field)


def test_a_damping_ratio_of_one_or_more_is_refused_with_its_bound(rigid_body_model: BodyModel) -> None:
    """ζ ≥ 1 is no oscillator (its damped frequency would be 0 or imaginary): the parameter table
    names the bound, and the filter refuses such a config made in Python."""
    from biomech_ekf.estimation.ekf import FilterConfig, MotionEKF

    name = "process_noise.unobserved_oscillator_damping"
    assert check_values({name: 0.0})[name] == 0.0 and check_values({name: 0.99})[name] == 0.99
    with pytest.raises(ConfigError, match="must be below 1"):
        check_values({name: 1.0})
    with pytest.raises(ValueError, match=r"damping ratio in \[0, 1\)"):
        MotionEKF(rigid_body_model, FilterConfig(unobserved_oscillator_damping=1.2))


def test_the_marker_matching_bounds_must_bracket_one(rigid_body_model: BodyModel) -> None:
    """The matched marker variance may go down to min_scale and up to max_scale: a min above 1 or a
    max below 1 is refused by the parameter table with its bound, and by the filter in Python."""
    from biomech_ekf.estimation.ekf import FilterConfig, MotionEKF

    low, high = "noise.marker_matching_min_scale", "noise.marker_matching_max_scale"
    checked = check_values({low: 1.0, high: 1.0})
    assert (checked[low], checked[high]) == (1.0, 1.0)
    with pytest.raises(ConfigError, match="must be at most 1"):
        check_values({low: 1.5})
    with pytest.raises(ConfigError, match="must be at least 1"):
        check_values({high: 0.5})
    with pytest.raises(ValueError, match="must bracket 1"):
        MotionEKF(rigid_body_model, FilterConfig(marker_noise_scale_max=0.5))
