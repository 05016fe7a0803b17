"""Configuration, file and calibration faults (issue 12): each gives one clear line, or a warning
that is shown, instead of a traceback or a silently wrong result."""

from __future__ import annotations

import re
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.errors import BagError, ConfigError, ModelError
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


@pytest.mark.parametrize(
    ("body", "reason"),
    [
        ("  ros__parameters: 5\n", "'fusion_node/ros__parameters' must be a mapping"),
        ("  other: 1\n  ros__parameters: {}\n", "'fusion_node/other' holds a value where a node is due"),
        ("  ros__parameters:\n    force_plates:\n      l.origin_m: [0.1, 0, 0]\n", "of one type"),
        ("  ros__parameters:\n    topics:\n      imus: [[a], [b]]\n", "must be numbers, strings or booleans"),
    ],
)
def test_parameter_files_rcl_refuses_are_refused_with_the_reason(tmp_path: Path, body: str, reason: str) -> None:
    """rclpy.init raises an RCLError traceback for these (checked by hand with rclpy); replay read them."""
    path = tmp_path / "params.yaml"
    path.write_text("fusion_node:\n" + body, encoding="utf-8")
    with pytest.raises(ConfigError, match=re.escape(reason)):
        read_parameter_file(path)


def test_parameter_files_rcl_reads_are_still_read(tmp_path: Path) -> None:
    path = tmp_path / "params.yaml"
    path.write_text(
        "/**:\n  ros__parameters:\n    topics:\n      imus: [a, b]\n"
        "ns:\n  fusion_node:\n    ros__parameters: {}\n"
        "fusion_node:\n  ros__parameters:\n    noise:\n      imu_std_overrides: ['x=1e-2,0.1']\n",
        encoding="utf-8",
    )
    assert read_parameter_file(path) == {"noise.imu_std_overrides": ["x=1e-2,0.1"]}


@pytest.mark.parametrize("kind", ["invalid", "binary", "missing", "structure"])
def test_fusion_node_checks_its_params_file_before_rclpy_init(
    tmp_path: Path, kind: str, capfd: pytest.CaptureFixture[str]
) -> None:
    """rclpy.init raised an RCLError traceback for a params file it cannot parse."""
    pytest.importorskip("rclpy")
    from biomech_ekf.nodes.fusion_node import main

    if kind == "invalid":
        path = _params(tmp_path, "    variant: [unclosed\n")
    elif kind == "structure":
        path = _params(tmp_path, "    topics:\n      imus: [1, a]\n")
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


def test_untracked_markers_are_counted_apart_from_unknown_labels_without_a_warning(tmp_path: Path) -> None:
    """A model's ``untracked_markers`` (labels a lab's files carry that it leaves out on purpose, as
    ``scale`` writes them) are counted, shown in /diagnostics, not warned about; other unknown
    labels still are; export keeps the list."""
    from biomech_ekf.cli.export_model import export_model
    from biomech_ekf.measurements import MarkerFrame
    from biomech_ekf.pipeline import Pipeline, PipelineConfig
    from biomech_ekf.pipeline.diagnostics import statuses

    path = _rigid_copy(tmp_path, yaml_text=_RIGID_YAML.replace("imus:", "untracked_markers: [R.Elbow]\nimus:", 1))
    model = BodyModel.load(path)
    assert model.untracked_marker_labels == {"R.Elbow"}
    pipeline = Pipeline(model, PipelineConfig())
    labels = (*model.marker_labels, "R.Elbow", "GHOST")
    lifted = np.array([m.position_m for m in model.markers]) + np.array([0.0, 0.0, 1.0])
    positions = np.vstack([lifted, np.ones((2, 3))])
    for k in range(3):
        pipeline.push(MarkerFrame(0.01 * k, labels, positions), 0.01 * k)
    assert pipeline.stats.untracked_labels == {"R.Elbow": 3}
    assert pipeline.stats.unknown_labels == {"GHOST": 3}
    assert [w for w in pipeline.warnings if "R.Elbow" in w] == [] and any("GHOST" in w for w in pipeline.warnings)
    filter_entry = statuses(pipeline)[-1]
    assert filter_entry.values["untracked_labels"] == "3" and filter_entry.values["unknown_labels"] == "3"
    exported = BodyModel.load(export_model(path, tmp_path / "exported")[-1])
    assert exported.untracked_marker_labels == {"R.Elbow"}


@pytest.mark.parametrize(
    ("entry", "reason"),
    [
        ("untracked_markers: [RB1]", r"untracked_markers \['RB1'\] are in the marker set too"),
        ("untracked_markers: R.Elbow", "untracked_markers must be a list of marker labels"),
    ],
)
def test_a_bad_untracked_marker_list_is_refused(tmp_path: Path, entry: str, reason: str) -> None:
    path = _rigid_copy(tmp_path, yaml_text=_RIGID_YAML.replace("imus:", f"{entry}\nimus:", 1))
    with pytest.raises(ModelError, match=reason):
        BodyModel.load(path)


def test_a_binary_model_file_is_a_model_error(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match=r"not a text .UTF-8. file"):
        BodyModel.load(_binary(tmp_path, "model.yaml"))
    path = _rigid_copy(tmp_path)
    (path.parent / "rigid_body.urdf").write_bytes(bytes(range(128, 256)))
    with pytest.raises(ModelError, match=r"rigid_body\.urdf is not a text"):
        BodyModel.load(path)


# ---------------------------------------------------------------------- bags and the CLI
@pytest.fixture(scope="module")
def mcap_bag(tmp_path_factory: pytest.TempPathFactory, rigid_body_model: BodyModel) -> Path:
    """A 2 s simulated rigid-body session as an mcap bag (markers, one IMU, truth)."""
    from biomech_ekf.simulation import SimulationConfig, simulate_session, write_session_bag

    session = simulate_session(rigid_body_model, SimulationConfig(duration_s=2.0, still_s=0.5, onset_s=0.5, seed=3))
    return write_session_bag(session, rigid_body_model, tmp_path_factory.mktemp("mcap") / "bag", storage="mcap")


def _break_first_message_length(mcap: Path) -> None:
    """Set the length of the first Message record of the first (uncompressed) chunk to 2⁶⁴ − 1,
    what rosbags' mcap reader turns into an OverflowError while iterating."""
    data = bytearray(mcap.read_bytes())
    pos = 8  # past the magic
    while data[pos] != 0x06:  # records: opcode (1 byte), length (uint64), body; 0x06 = Chunk
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    body = pos + 9  # start time, end time, uncompressed size (3 × uint64), CRC (uint32), compression
    struct.pack_into("<I", data, body + 24, 0)  # CRC 0: not checked
    assert struct.unpack_from("<I", data, body + 28)[0] == 0, "the chunk is compressed"
    record = body + 32 + 8  # past the empty compression string and the records' length
    while data[record] != 0x05:  # 0x05 = Message
        record += 9 + struct.unpack_from("<Q", data, record + 1)[0]
    struct.pack_into("<Q", data, record + 1, 2**64 - 1)
    mcap.write_bytes(bytes(data))


def _one_line_error(capsys: pytest.CaptureFixture[str], code: int, *fragments: str) -> str:
    err = capsys.readouterr().err
    assert code == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def test_a_damaged_mcap_bag_is_one_line_not_an_overflow_traceback(
    tmp_path: Path, mcap_bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from biomech_ekf.bag.reader import BagReader
    from biomech_ekf.cli.main import main

    damaged = tmp_path / "damaged"
    shutil.copytree(mcap_bag, damaged)
    _break_first_message_length(next(damaged.glob("*.mcap")))
    with BagReader(damaged) as bag, pytest.raises(BagError, match=r"is damaged .*OverflowError") as info:
        list(bag.read_measurements(imu_topics=None))
    assert isinstance(info.value.__cause__, OverflowError)
    code = main(["replay", str(damaged), "--out", str(tmp_path / "out"), "--model", str(RIGID), "--quiet"])
    _one_line_error(capsys, code, "is damaged")


def _copy_bag(source: Path, target: Path, skip: tuple[str, ...] = (), empty: tuple[str, ...] = ()) -> Path:
    """``source`` without the messages of ``skip`` (their topics stay, empty) plus empty Imu topics."""
    from biomech_ekf.bag.reader import BagReader
    from biomech_ekf.bag.writer import BagWriter
    from biomech_ekf.msgs import typestore as ts

    with BagReader(source) as bag, BagWriter(target) as writer:
        for topic, msgtype in bag.contents.topic_types.items():
            writer.add_topic(topic, msgtype)
        for topic in empty:
            writer.add_topic(topic, ts.IMU)
        for topic, _, log_ns, raw in bag.iter_raw():
            if topic not in skip:
                writer.write_raw(topic, log_ns, raw)
    return target


def test_imu_topics_without_messages_in_a_full_replay(
    tmp_path: Path, mcap_bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every IMU topic empty: refused (the full variant would run on markers alone); one empty
    topic among others: a warning in the replay's output."""
    from biomech_ekf.cli.main import main

    silent = _copy_bag(mcap_bag, tmp_path / "silent", skip=("/imu/body_imu",))
    code = main(["replay", str(silent), "--out", str(tmp_path / "o1"), "--model", str(RIGID), "--quiet"])
    _one_line_error(capsys, code, "IMU topics", "hold no message", "/imu/body_imu: 0 msgs", "--variant markers")

    spare = _copy_bag(mcap_bag, tmp_path / "spare", empty=("/imu/spare",))
    code = main(["replay", str(spare), "--out", str(tmp_path / "o2"), "--model", str(RIGID), "--quiet"])
    assert code == 0
    assert "warning: IMU topic /imu/spare holds no message" in capsys.readouterr().err


def test_replay_takes_model_file_from_params_and_score_takes_a_truth_topic(
    tmp_path: Path, mcap_bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """replay --params used the default full body whatever model_file said (a missing path
    too); with stderr not a terminal (captured here) no progress bar is drawn; score reads the
    truth from --truth-topic."""
    from biomech_ekf.cli.main import main

    missing = _params(tmp_path, f"    model_file: {tmp_path / 'nowhere.yaml'}\n", "missing.yaml")
    code = main(["replay", str(mcap_bag), "--out", str(tmp_path / "o0"), "--params", str(missing)])
    _one_line_error(capsys, code, "nowhere.yaml does not exist")

    params = _params(tmp_path, f"    model_file: {RIGID}\n    variant: markers\n")
    out = tmp_path / "out"
    assert main(["replay", str(mcap_bag), "--out", str(out), "--params", str(params)]) == 0  # progress on
    captured = capsys.readouterr()
    assert "estimates (markers)" in captured.out
    assert "replay markers" not in captured.err and "msg/s" not in captured.err, captured.err

    # The estimates scored against themselves: zero error, read from the topic named.
    assert main(["score", str(out), str(out), "--truth-topic", "/joint_state_full", "--model", str(RIGID)]) == 0
    table = capsys.readouterr().out
    assert "root translation           0.00 mm" in table
    code = main(["score", str(out), str(out), "--truth-topic", "/joint_states", "--model", str(RIGID)])
    _one_line_error(capsys, code, "/joint_states", "no trajectory_msgs/JointTrajectory topic")


def test_export_model_cli_writes_a_model_file_that_loads(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from biomech_ekf.cli.main import main

    assert main(["export-model", "--model", str(RIGID), "--out-dir", str(tmp_path / "x")]) == 0
    assert f"wrote {tmp_path / 'x' / 'rigid_body.yaml'}" in capsys.readouterr().out
    again = BodyModel.load(tmp_path / "x" / "rigid_body.yaml")
    assert again.marker_labels == BodyModel.load(RIGID).marker_labels
    code = main(["export-model", "--model", str(tmp_path / "x" / "rigid_body.yaml"), "--out-dir", str(tmp_path / "x")])
    _one_line_error(capsys, code, "would overwrite the model file")


# ---------------------------------------------------------------------- calibration
@pytest.fixture(scope="module")
def still_session(rigid_body_model: BodyModel):
    """3 s of a rigid body standing still (markers with cluster, one IMU)."""
    from biomech_ekf.simulation import SimulationConfig, simulate_session

    config = SimulationConfig(duration_s=3.0, still_s=3.0, onset_s=0.5, seed=5, dropout_probability=0.0)
    return simulate_session(rigid_body_model, config)


@pytest.fixture(scope="module")
def still_bag(tmp_path_factory: pytest.TempPathFactory, still_session, rigid_body_model: BodyModel) -> Path:
    from biomech_ekf.simulation import write_session_bag

    return write_session_bag(still_session, rigid_body_model, tmp_path_factory.mktemp("still") / "bag")


def test_an_imu_sending_nan_is_not_reported_as_sending_nothing(
    tmp_path: Path, still_session, still_bag: Path, rigid_body_model: BodyModel
) -> None:
    import dataclasses

    from biomech_ekf.calibration import calibrate_bag, calibrate_static
    from biomech_ekf.errors import CalibrationError
    from biomech_ekf.simulation import write_session_bag

    nan = [dataclasses.replace(s, angular_velocity_rad_s=np.full(3, np.nan)) for s in still_session.imu_samples]
    with pytest.raises(CalibrationError, match=r"sent no finite samples \(\d+ with NaN/inf gyro") as info:
        calibrate_static(rigid_body_model, still_session.marker_frames, nan)
    assert "sent nothing" not in str(info.value)

    bag = write_session_bag(dataclasses.replace(still_session, imu_samples=nan), rigid_body_model, tmp_path / "nan")
    with pytest.raises(CalibrationError, match=r"/imu/body_imu: \d+ messages rejected .*non-finite gyro"):
        calibrate_bag(bag, rigid_body_model, static=(0.2, 2.2))


def test_calibrate_accepts_a_window_from_the_bag_end_and_quotes_it(
    tmp_path: Path, still_bag: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """argparse took '-2:-1' for an option ('expected one argument')."""
    from biomech_ekf.cli.main import main

    out = tmp_path / "calibration.yaml"
    assert main(["calibrate", str(still_bag), "--static", "-2.5:-0.5", "--out", str(out), "--model", str(RIGID)]) == 0
    assert out.is_file()
    # A window past the bag: the message quotes it as typed, from the bag start and in stamps.
    code = main(["calibrate", str(still_bag), "--static", "-9:-8", "--out", str(out), "--model", str(RIGID)])
    _one_line_error(capsys, code, "'-9:-8' (-6.00..-5.00 s from the bag start, stamps", "holds no measurement")


def test_a_short_static_window_is_used_with_a_warning_quoting_it(still_bag: Path, rigid_body_model: BodyModel) -> None:
    """A 0.7 s still phase, and optical data starting late in the window, were refused (< 1 s)."""
    from biomech_ekf.calibration import calibrate_bag
    from biomech_ekf.calibration.windows import TimeWindow
    from biomech_ekf.errors import CalibrationError

    calibration = calibrate_bag(still_bag, rigid_body_model, static=TimeWindow.parse("1:1.7"))
    assert any(
        "static window '1:1.7' (1.00..1.70 s from the bag start" in w and "is short" in w for w in calibration.warnings
    )
    with pytest.raises(CalibrationError, match=r"window '1:1.3' .* too short: its marker frames span 0.30 s"):
        calibrate_bag(still_bag, rigid_body_model, static=TimeWindow.parse("1:1.3"))


def test_late_optical_data_shorten_the_window_with_a_warning(
    tmp_path: Path, still_bag: Path, rigid_body_model: BodyModel
) -> None:
    from biomech_ekf.bag.reader import BagReader
    from biomech_ekf.bag.writer import BagWriter
    from biomech_ekf.calibration import calibrate_bag
    from biomech_ekf.msgs import typestore as ts

    late = tmp_path / "late"
    with BagReader(still_bag) as bag, BagWriter(late) as writer:
        for topic, msgtype in bag.contents.topic_types.items():
            writer.add_topic(topic, msgtype)
        for topic, msgtype, log_ns, raw in bag.iter_raw():
            if msgtype != ts.MARKER_ARRAY or log_ns >= 1_300_000_000:  # the mocap starts at 1.3 s
                writer.write_raw(topic, log_ns, raw)
    calibration = calibrate_bag(late, rigid_body_model, static=(0.0, 2.0))
    warning = next(w for w in calibration.warnings if "is short" in w)
    assert "'0:2' (0.00..2.00 s from the bag start" in warning and "stamps 1.300.." in warning


def test_a_window_in_header_stamps_or_from_the_end_resolves_on_the_header_clock() -> None:
    from biomech_ekf.calibration.windows import TimeWindow
    from biomech_ekf.errors import CalibrationError

    # A live bag: log times 1.7e9 + 0..60 s, header stamps 0.05 s earlier.
    start, end, offset = 1.7e9, 1.7e9 + 60.0, -0.05
    assert TimeWindow.parse("1:3").resolve(start, end, offset) == pytest.approx((1.7e9 + 0.95, 1.7e9 + 2.95))
    assert TimeWindow.parse("-3:-1").resolve(start, end, offset) == pytest.approx((1.7e9 + 56.95, 1.7e9 + 58.95))
    absolute = TimeWindow.parse(f"{1.7e9 + 10}:{1.7e9 + 12}").resolve(start, end, offset)
    assert absolute == pytest.approx((1.7e9 + 10, 1.7e9 + 12))
    with pytest.raises(CalibrationError, match="ends before it starts"):
        TimeWindow.parse("50:-20").resolve(start, end, offset)
    with pytest.raises(CalibrationError, match="ends before it starts"):
        TimeWindow.parse("-1:-2")
