"""The biomech-ekf command line: a simulate → replay → score round trip, and user errors."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.bag.writer import BagWriter
from biomech_ekf.cli.main import main
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import typestore as ts

RIGID = str(Path(__file__).resolve().parents[1] / "config" / "models" / "rigid_body" / "rigid_body.yaml")


@pytest.fixture(scope="module")
def simulated_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    bag = tmp_path_factory.mktemp("cli") / "session"
    assert main(["simulate", "--out", str(bag), "--model", RIGID, "--duration", "5", "--seed", "3"]) == 0
    return bag


@pytest.mark.parametrize("variant", ["markers", "gyro", "full"])
def test_simulate_replay_score_round_trip(simulated_bag: Path, tmp_path: Path, variant: str) -> None:
    out = tmp_path / f"estimates_{variant}"
    calibration = tmp_path / "calibration.yaml"
    assert (
        main(["calibrate", str(simulated_bag), "--static", "0.2:2.2", "--out", str(calibration), "--model", RIGID]) == 0
    )
    args = ["replay", str(simulated_bag), "--out", str(out), "--model", RIGID, "--variant", variant, "--quiet"]
    assert main([*args, "--calibration", str(calibration)]) == 0
    figures = tmp_path / "score.json"
    assert main(["score", str(out), str(simulated_bag), "--model", RIGID, "--json", str(figures)]) == 0
    result = json.loads(figures.read_text())
    root_rotation = [result["per_coordinate"][name]["position"] for name in ("root_rz", "root_ry", "root_rx")]
    limit = {"markers": 1.5, "gyro": 0.5, "full": 0.5}[variant]  # degrees: markers-only is noisier
    assert max(root_rotation) < limit, root_rotation
    assert result["samples"] > 400


def _marker_bag(path: Path, labels: list[str], positions: np.ndarray, count: int = 5) -> Path:
    with BagWriter(path) as writer:
        writer.add_topic("/markers", ts.MARKER_ARRAY)
        for k in range(count):
            writer.write("/markers", 0.01 * k, cv.marker_array_msg(0.01 * k, labels, positions, "world"))
    return path


def test_a_bag_without_the_marker_topic_is_refused_with_the_topics_present(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tmp_path / "imu_only"
    with BagWriter(bag) as writer:
        writer.add_topic("/imu/body_imu", ts.IMU)
        writer.write("/imu/body_imu", 0.0, cv.imu_msg(0.0, "body_imu", [0, 0, 0], [0, 0, 9.81], 0.01, 0.1))
    code = main(["replay", str(bag), "--out", str(tmp_path / "out"), "--model", RIGID, "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert "/markers" in err and "/imu/body_imu" in err
    assert "Traceback" not in err


def test_millimetre_markers_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    labels = ["RB1", "RB2", "RB3", "RB4"]
    bag = _marker_bag(
        tmp_path / "mm", labels, np.array([[150.0, 100, 1050], [-150, 100, 1050], [-150, -100, 1050], [150, -100, 950]])
    )
    code = main(
        ["replay", str(bag), "--out", str(tmp_path / "out"), "--model", RIGID, "--variant", "markers", "--quiet"]
    )
    assert code == 2
    assert "millimetres" in capsys.readouterr().err


def test_labels_that_match_nothing_are_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = _marker_bag(tmp_path / "labels", ["A", "B", "C"], np.array([[0.1, 0, 1], [0, 0.1, 1], [0, 0, 1.1]]))
    code = main(
        ["replay", str(bag), "--out", str(tmp_path / "out"), "--model", RIGID, "--variant", "markers", "--quiet"]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert "A, B, C" in err and "RB1" in err


def test_a_broken_parameter_file_is_refused(
    simulated_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    params = tmp_path / "bad.yaml"
    params.write_text("fusion_node:\n  ros__parameters:\n    noise:\n      marker_std_m: -0.002\n")
    code = main(["replay", str(simulated_bag), "--out", str(tmp_path / "o"), "--model", RIGID, "--params", str(params)])
    assert code == 2
    assert "noise.marker_std_m" in capsys.readouterr().err


def _with_markers_replaced(source: Path, path: Path, start_s: float, end_s: float, empty: bool) -> Path:
    """The bag with its MarkerArrays in [start_s, end_s) replaced by empty ones (or dropped)."""
    from biomech_ekf.bag.reader import iter_raw

    nothing = ts.serialize(ts.message_class(ts.MARKER_ARRAY)(markers=[]))
    with BagWriter(path) as writer:
        for topic, msgtype, log_ns, raw in iter_raw(source):
            if topic not in writer.topics:
                writer.add_topic(topic, msgtype)
            if topic == "/markers" and start_s <= log_ns / 1e9 < end_s:
                if not empty:
                    continue
                raw = nothing
            writer.write_raw(topic, log_ns, raw)
    return path


@pytest.mark.parametrize("empty", [True, False])
def test_replay_summary_names_the_marker_loss_and_each_imu(
    simulated_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], empty: bool
) -> None:
    bag = _with_markers_replaced(simulated_bag, tmp_path / "loss", 3.0, 3.5, empty)
    out = tmp_path / "out"
    assert main(["replay", str(bag), "--out", str(out), "--model", RIGID, "--variant", "full", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "gated_imu_samples=body_imu=" in printed
    if empty:
        assert "empty marker frames stamped at arrival: 50 " in printed
        assert "estimates at IMU stamps" not in printed
    else:
        assert "empty marker frames" not in printed
        # 0.5 s without frames at 100 Hz: from the first IMU stamp 1.5 frame periods after the last frame
        found = re.search(r"estimates at IMU stamps while no marker frame came: (\d+) \(output.rate_hz\)", printed)
        assert found and 48 <= int(found.group(1)) <= 50
    covariance = (
        r"IMU body_imu: message covariance used for (\d+) of \1 samples, raised to the configured noise.\* std "
        r"\(its floor\) on \1; noise.use_message_covariance: false uses the configured stds only"
    )
    assert re.search(covariance, printed) and printed.count("message covariance used") == 1  # once per IMU
    params = tmp_path / "params.yaml"
    params.write_text("fusion_node:\n  ros__parameters:\n    noise:\n      use_message_covariance: false\n")
    again = ["replay", str(bag), "--out", str(tmp_path / "o2"), "--model", RIGID, "--quiet", "--params", str(params)]
    assert main(again) == 0
    assert "message covariance used" not in capsys.readouterr().out


def test_replay_counts_the_messages_it_could_not_read(
    simulated_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An IMU message with NaN and a corrupt MarkerArray: skipped, and counted in the summary under
    their sources as the node's /diagnostics counts them (invalid messages, rejections)."""
    from biomech_ekf.bag.reader import iter_raw

    bag = tmp_path / "bad"
    nan_imu = ts.serialize(cv.imu_msg(1.0, "body_imu", (np.nan, 0, 0), (0, 0, 9.8)))
    broken = {"/imu/body_imu": nan_imu, "/markers": b"\x00\x01\x00\x00\xff"}
    seen: set[str] = set()
    with BagWriter(bag) as writer:
        for topic, msgtype, log_ns, raw in iter_raw(simulated_bag):
            if topic not in writer.topics:
                writer.add_topic(topic, msgtype)
            if topic in broken and topic not in seen and log_ns > 2e9:
                seen.add(topic)
                raw = broken[topic]
            writer.write_raw(topic, log_ns, raw)
    assert seen == set(broken)
    out = tmp_path / "out"
    assert main(["replay", str(bag), "--out", str(out), "--model", RIGID, "--variant", "full", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "rejected_invalid_message=2; invalid_messages=2;" in printed  # was "invalid_messages=not counted"


def test_force_plates_through_the_pipeline(tmp_path: Path) -> None:
    """replay --params with a force plate: its wrenches reach the Pipeline's inverse dynamics, and
    the residual at the root of a body the plate carries vanishes (without the plate, it is m g)."""
    from biomech_ekf.bag.estimates import JOINT_STATE_FULL
    from biomech_ekf.cli.replay import series_from_trajectory_topic
    from biomech_ekf.model.body_model import BodyModel
    from biomech_ekf.simulation import SimulationConfig, simulate_session, write_session_bag

    model = BodyModel.load(RIGID)
    config = SimulationConfig(duration_s=2.0, still_s=0.5, force_plates=True, force_plate_segments={"plate": "body"})
    bag = write_session_bag(simulate_session(model, config), model, tmp_path / "plates")
    params = tmp_path / "plates.yaml"
    params.write_text(
        "fusion_node:\n  ros__parameters:\n    force_plates:\n      names: [plate]\n"
        "      plate: {topic: force_plate/plate, segment: body}\n"
    )
    vertical = {}
    for name, extra in (("with", ["--params", str(params)]), ("without", [])):
        out = tmp_path / f"out_{name}"
        assert main(["replay", str(bag), "--out", str(out), "--model", RIGID, "--quiet", *extra]) == 0
        series = series_from_trajectory_topic(out, JOINT_STATE_FULL)
        settled = series.times_s >= 0.5
        vertical[name] = np.abs(series.effort[settled, series.names.index("root_tz")])
    weight = sum(i.mass for i in model.pin_model.inertias) * 9.81
    assert np.median(vertical["without"]) > 0.8 * weight  # the root carries the weight ...
    assert np.median(vertical["with"]) < 0.1 * weight  # ... unless the plate does


def test_demo_runs_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``biomech-ekf demo`` (short): simulate, calibrate, the three variants, the table, the plot."""
    assert main(["demo", "--out-dir", str(tmp_path), "--duration", "3"]) == 0
    printed = capsys.readouterr().out
    rows = {
        line.split()[0]: line.split()[1:]
        for line in printed.splitlines()
        if line.split()[:1] in (["markers"], ["gyro"], ["full"])
    }
    assert set(rows) == {"markers", "gyro", "full"}
    for variant, values in rows.items():
        angle_deg = float(values[0])
        assert 0.0 < angle_deg < 2.0, (variant, values)  # every variant tracks the joints
    for name in ("calibration.yaml", "demo.png", "estimates_markers", "estimates_gyro", "estimates_full"):
        assert (tmp_path / name).exists(), name
