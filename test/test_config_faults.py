"""Configuration, file and calibration faults (issue 12): each gives one clear line, or a warning
that is shown, instead of a traceback or a silently wrong result."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from biomech_ekf.errors import ConfigError, ModelError
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline.parameters import check_values, read_parameter_file

CONFIG = Path(__file__).resolve().parents[1] / "config"
RIGID_DIR = CONFIG / "models" / "rigid_body"
RIGID = RIGID_DIR / "rigid_body.yaml"


def _params(tmp_path: Path, body: str, name: str = "params.yaml") -> Path:
    path = tmp_path / name
    path.write_text("fusion_node:\n  ros__parameters:\n" + body, encoding="utf-8")
    return path


def _binary(tmp_path: Path, name: str) -> Path:
    path = tmp_path / name
    path.write_bytes(bytes(range(128, 256)) * 4)  # no valid UTF-8 start byte among them
    return path


# ---------------------------------------------------------------------- parameter files
def test_a_binary_parameter_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"not a text .UTF-8. file"):
        read_parameter_file(_binary(tmp_path, "params.yaml"))


@pytest.mark.parametrize("value", [0.5, 2e-3, 20.0])
def test_a_count_parameter_given_a_fraction_is_refused_not_truncated(value: float) -> None:
    """The node gets 0.5 / 2e-3 as doubles; int() made them 0 (relock_frames 0: gating off)."""
    with pytest.raises(ConfigError, match=r"gating\.relock_frames .*must be a whole number"):
        check_values({"gating.relock_frames": value})
    assert check_values({"gating.relock_frames": 3})["gating.relock_frames"] == 3


def test_replay_and_node_agree_on_2e_3(tmp_path: Path) -> None:
    """replay reads '2e-3' (a string to PyYAML), the node 0.002 (a double to rcl): the same verdict."""
    path = _params(tmp_path, "    noise:\n      marker_std_m: 2e-3\n    divergence:\n      frames: 2e-3\n")
    text = read_parameter_file(path)
    node = {"noise.marker_std_m": 0.002, "divergence.frames": 0.002}
    for values in (text, node):
        assert check_values({"noise.marker_std_m": values["noise.marker_std_m"]})["noise.marker_std_m"] == 0.002
        with pytest.raises(ConfigError, match=r"divergence\.frames"):
            check_values({"divergence.frames": values["divergence.frames"]})


@pytest.mark.parametrize("kind", ["invalid", "binary", "missing"])
def test_fusion_node_checks_its_params_file_before_rclpy_init(
    tmp_path: Path, kind: str, capfd: pytest.CaptureFixture[str]
) -> None:
    """rclpy.init raised an RCLError traceback for a params file it cannot parse."""
    pytest.importorskip("rclpy")
    from biomech_ekf.nodes.fusion_node import main

    if kind == "invalid":
        path = _params(tmp_path, "    variant: [unclosed\n")
    elif kind == "binary":
        path = _binary(tmp_path, "params.yaml")
    else:
        path = tmp_path / "absent.yaml"
    with pytest.raises(SystemExit) as exit_info:
        main(["fusion_node", "--ros-args", "--params-file", str(path)])
    assert exit_info.value.code == 2
    err = capfd.readouterr().err
    assert "cannot start" in err and str(path) in err and "Traceback" not in err
    assert len([line for line in err.splitlines() if line.strip()]) == 1


# ---------------------------------------------------------------------- model files
def _rigid_copy(tmp_path: Path, urdf_edit: tuple[str, str] | None = None, yaml_text: str | None = None) -> Path:
    folder = tmp_path / "model"
    shutil.copytree(RIGID_DIR, folder)
    if urdf_edit is not None:
        urdf = folder / "rigid_body.urdf"
        text = urdf.read_text(encoding="utf-8")
        assert urdf_edit[0] in text
        urdf.write_text(text.replace(*urdf_edit), encoding="utf-8")
    if yaml_text is not None:
        (folder / "rigid_body.yaml").write_text(yaml_text, encoding="utf-8")
    return folder / "rigid_body.yaml"


def test_urdf_masses_in_grams_are_refused(tmp_path: Path) -> None:
    path = _rigid_copy(tmp_path, ('<mass value="2.0"/>', '<mass value="2000.0"/>'))
    with pytest.raises(ModelError, match=r"2000 kg in total.*grams"):
        BodyModel.load(path)


def test_a_negative_mass_is_named_as_such(tmp_path: Path) -> None:
    """It was reported as a 'massless helper link'."""
    path = _rigid_copy(tmp_path, ('<mass value="2.0"/>', '<mass value="-2.0"/>'))
    with pytest.raises(ModelError, match=r"'body' -2 kg") as info:
        BodyModel.load(path)
    assert "massless" not in str(info.value)


_RIGID_YAML = RIGID.read_text(encoding="utf-8")


def test_a_cluster_label_equal_to_a_model_marker_is_refused(tmp_path: Path) -> None:
    path = _rigid_copy(tmp_path, yaml_text=_RIGID_YAML.replace("body_imu_c1:", "RB1:"))
    with pytest.raises(ModelError, match="cluster marker 'RB1' has the label of model marker 'RB1'"):
        BodyModel.load(path)


@pytest.mark.parametrize(
    ("old", "new", "where"),
    [
        ("[0.15, 0.10, 0.05]", "[150.0, 100.0, 50.0]", "marker 'RB1' position_m"),
        ("[0.02, -0.03, 0.05]", "[20.0, -30.0, 50.0]", "IMU 'body_imu' position_m"),
        ("[0.03, 0.0, 0.01]", "[30.0, 0.0, 10.0]", "cluster marker 'body_imu_c1' position"),
    ],
)
def test_positions_in_millimetres_are_refused(tmp_path: Path, old: str, new: str, where: str) -> None:
    assert old in _RIGID_YAML
    path = _rigid_copy(tmp_path, yaml_text=_RIGID_YAML.replace(old, new, 1))
    with pytest.raises(ModelError, match=rf"{where} .* m from the frame origin .*millimetres"):
        BodyModel.load(path)


def test_an_unknown_top_level_key_of_a_model_file_is_refused(tmp_path: Path) -> None:
    path = _rigid_copy(tmp_path, yaml_text=_RIGID_YAML.replace("imus:", "imu:"))
    with pytest.raises(ModelError, match="unknown key 'imu'; a model file has: name, urdf"):
        BodyModel.load(path)


def test_a_binary_model_file_is_a_model_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match=r"not a text .UTF-8. file"):
        BodyModel.load(_binary(tmp_path, "model.yaml"))
    path = _rigid_copy(tmp_path)
    (path.parent / "rigid_body.urdf").write_bytes(bytes(range(128, 256)))
    with pytest.raises(ModelError, match=r"rigid_body\.urdf is not a text"):
        BodyModel.load(path)
