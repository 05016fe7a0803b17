"""IMU clock offsets from the markers (calibration/time_offset.py) and the pipeline applying them."""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from biomech_ekf.bench.baselines import ekf_series
from biomech_ekf.calibration import collect_window, load_calibration, save_calibration
from biomech_ekf.calibration.time_offset import TimeOffsetConfig, estimate_time_offsets
from biomech_ekf.cli.main import main
from biomech_ekf.errors import CalibrationError, ModelError
from biomech_ekf.evaluation import score
from biomech_ekf.measurements import ImuSample
from biomech_ekf.model.body_model import GROUP_ROOT_ROTATION, BodyModel
from biomech_ekf.pipeline.diagnostics import statuses
from biomech_ekf.pipeline.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.time_alignment import AlignmentConfig
from biomech_ekf.simulation import SimulationConfig, simulate_session

ROOT = Path(__file__).resolve().parents[1]
RIGID = ROOT / "config" / "models" / "rigid_body" / "rigid_body.yaml"
IMU_LATE_S = 0.007  # the IMU stamps its samples this late: the offset to find is -0.007 s
STILL = (0.0, 2.4)  # the simulator holds the start pose for still_s = 2.5 s
MOVING = (2.5, 8.0)


@pytest.fixture(scope="module")
def rigid() -> tuple[BodyModel, object, list[ImuSample]]:
    model = BodyModel.load(RIGID)
    session = simulate_session(model, SimulationConfig(duration_s=8.0, seed=4))
    delayed = simulate_session(model, SimulationConfig(duration_s=8.0, seed=4, imu_stamp_delay_s=IMU_LATE_S))
    late = delayed.imu_samples
    assert [s.stamp_s for s in late] == [s.stamp_s + IMU_LATE_S for s in session.imu_samples]
    assert all(
        np.array_equal(a.angular_velocity_rad_s, b.angular_velocity_rad_s)
        for a, b in zip(late, session.imu_samples, strict=True)
    )
    return model, session, late


def _window(session, samples: list[ImuSample], span: tuple[float, float]):
    frames = collect_window(session.marker_frames, *span).marker_frames
    return frames, [s for s in samples if span[0] <= s.stamp_s <= span[1]]


def test_finds_a_late_imu_clock(rigid) -> None:
    model, session, late = rigid
    found = estimate_time_offsets(model, *_window(session, late, MOVING), session.gyro_biases)
    (name,) = model.imu_names
    assert abs(found[name].offset_s + IMU_LATE_S) < 0.5e-3
    assert found[name].correlation > 0.95
    # the same samples on time: no offset
    on_time = estimate_time_offsets(model, *_window(session, session.imu_samples, MOVING), session.gyro_biases)
    assert abs(on_time[name].offset_s) < 0.5e-3


def test_a_marker_gap_inside_the_window_is_left_out(rigid) -> None:
    model, session, late = rigid
    frames, samples = _window(session, late, MOVING)
    occluded = [
        replace(f, positions_m=np.full_like(f.positions_m, np.nan)) if 4.0 <= f.stamp_s < 4.6 else f for f in frames
    ]
    found = estimate_time_offsets(model, occluded, samples, session.gyro_biases)[model.imu_names[0]]
    assert abs(found.offset_s + IMU_LATE_S) < 0.5e-3
    # the gap (60 frames) and half a smoothing width each side of it are not compared
    assert found.samples <= len(frames) - 60 - 2 * 7


def test_every_full_body_imu_is_found(full_body_model: BodyModel) -> None:
    session = simulate_session(
        full_body_model,
        SimulationConfig(duration_s=9.0, seed=1, still_s=3.0, motion_style="stress", imu_stamp_delay_s=IMU_LATE_S),
    )
    # the pelvis turns least (1.18 rad/s RMS variation, the others 1.8 or more): refused at 1.5
    config = TimeOffsetConfig(min_rate_rad_s=1.5)
    found = estimate_time_offsets(
        full_body_model, *_window(session, session.imu_samples, (3.0, 9.0)), session.gyro_biases, config
    )
    assert list(found) == list(full_body_model.imu_names)
    own = {name: f for name, f in found.items() if not f.shared_because}
    assert sorted(set(found) - set(own)) == ["pelvis_imu"]
    errors_ms = {name: 1000.0 * abs(f.offset_s + IMU_LATE_S) for name, f in own.items()}
    assert max(errors_ms.values()) < 0.5, errors_ms  # measured: 0.33 ms at most
    pelvis = found["pelvis_imu"]
    assert "turned too steadily" in pelvis.shared_because
    assert pelvis.offset_s == pytest.approx(np.median([f.offset_s for f in own.values()]))


def test_a_still_or_short_window_is_refused(rigid) -> None:
    model, session, late = rigid
    with pytest.raises(CalibrationError, match="turned too steadily"):
        estimate_time_offsets(model, *_window(session, late, STILL), session.gyro_biases)
    with pytest.raises(CalibrationError, match="move for at least"):
        estimate_time_offsets(model, *_window(session, late, (3.0, 4.0)), session.gyro_biases)


def test_an_offset_beyond_the_search_range_is_refused(rigid) -> None:
    model, session, _ = rigid
    far = [replace(s, stamp_s=s.stamp_s + 0.3) for s in session.imu_samples]
    with pytest.raises(CalibrationError, match=r"end of the search range|correlates"):
        estimate_time_offsets(model, *_window(session, far, MOVING), session.gyro_biases)
    # found with a wider search
    wide = estimate_time_offsets(
        model, *_window(session, far, MOVING), session.gyro_biases, TimeOffsetConfig(max_offset_s=0.5)
    )
    assert abs(wide[model.imu_names[0]].offset_s + 0.3) < 0.5e-3
    with pytest.raises(CalibrationError, match="max_offset_s = 2"):
        estimate_time_offsets(
            model, *_window(session, far, MOVING), session.gyro_biases, TimeOffsetConfig(max_offset_s=2)
        )


def _angle_error_deg(
    model: BodyModel, session, samples: list[ImuSample], config: PipelineConfig | None = None
) -> float:
    """RMS of the root rotation error (deg) of the full variant over the movement."""
    config = config or PipelineConfig()
    series, _ = ekf_series(model, session.marker_frames, samples, Variant.FULL, session.gyro_biases, config)
    truth = session.truth_series()
    result = score(series, truth, model.coordinate_kinds, model.coordinate_groups, mask=series.times_s >= MOVING[0])
    rotation = np.array([g == GROUP_ROOT_ROTATION for g in result.groups])
    return float(np.sqrt(np.mean(result.rms["position"][rotation] ** 2)))


def test_the_pipeline_puts_imu_stamps_on_the_marker_clock(rigid) -> None:
    model, session, late = rigid
    (spec,) = model.imus
    synced = model.with_imus((replace(spec, time_offset_s=-IMU_LATE_S),))
    on_time = _angle_error_deg(model, session, session.imu_samples)
    shifted_back = _angle_error_deg(synced, session, late)
    # as stamped: without the pipeline's own search for the offset (test_imu_clock.py)
    as_recorded = _angle_error_deg(
        model, session, late, PipelineConfig(alignment=AlignmentConfig(imu_clock_window_s=0))
    )
    assert shifted_back == pytest.approx(on_time, rel=0.02, abs=1e-4)
    assert as_recorded > 10.0 * on_time  # measured: 0.63° against 0.02°
    # diagnostics say which stamps were moved
    series, pipeline = ekf_series(synced, session.marker_frames, late, Variant.FULL, session.gyro_biases)
    del series
    filter_values = statuses(pipeline)[-1].values
    assert filter_values["imu_time_offsets_ms"] == f"{spec.name}=-7.00"
    assert any("IMU stamps put on the marker clock" in w and "-7.00 ms" in w for w in pipeline.warnings)


def test_calibrate_writes_the_offsets_and_the_calibration_carries_them(rigid, tmp_path: Path) -> None:
    from biomech_ekf.simulation import write_session_bag

    model, session, late = rigid
    bag = write_session_bag(replace(session, imu_samples=late), model, tmp_path / "bag")
    out = tmp_path / "calibration.yaml"
    window = f"{MOVING[0]}:{MOVING[1]}"
    assert (
        main(
            [
                "calibrate",
                str(bag),
                "--static",
                "0:2.4",
                "--time-offsets",
                window,
                "--out",
                str(out),
                "--model",
                str(RIGID),
            ]
        )
        == 0
    )
    calibration = load_calibration(out, model)
    entry = calibration.imus[0]
    assert abs(entry.time_offset_s + IMU_LATE_S) < 0.5e-3
    assert entry.time_offset_fit["correlation"] > 0.95
    assert calibration.time_offset_window_s is not None
    assert re.search(r"clock: time offset -(6\.[5-9]|7\.[0-4]) ms", calibration.summary())
    applied, _, _ = calibration.apply(model)
    assert applied.imus[0].time_offset_s == entry.time_offset_s
    # round trip keeps it; a file without the key means 0
    save_calibration(calibration, tmp_path / "again.yaml")
    assert load_calibration(tmp_path / "again.yaml", model).imus[0].time_offset_s == entry.time_offset_s
    doc = yaml.safe_load(out.read_text())
    for entry_doc in doc["imus"].values():
        del entry_doc["time_offset_s"]
    (tmp_path / "old.yaml").write_text(yaml.safe_dump(doc))
    old = load_calibration(tmp_path / "old.yaml", model)
    assert old.imus[0].time_offset_s is None
    assert old.apply(model).model.imus[0].time_offset_s == 0.0
    # not calibrated: a model's own offset is kept
    (spec,) = model.imus
    declared = model.with_imus((replace(spec, time_offset_s=-0.004),))
    assert old.apply(declared).model.imus[0].time_offset_s == -0.004
    assert calibration.apply(declared).model.imus[0].time_offset_s == entry.time_offset_s
    for entry_doc in doc["imus"].values():
        entry_doc["time_offset_s"] = 4.0
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationError, match="time_offset_s = 4 s is beyond"):
        load_calibration(tmp_path / "bad.yaml", model)


def test_model_file_time_offset(tmp_path: Path) -> None:
    text = RIGID.read_text()
    doc = yaml.safe_load(text)
    imus = doc["imus"]  # inline in the rigid body's model file
    for entry in imus.values():
        entry["time_offset_s"] = -0.004
    path = tmp_path / "model.yaml"
    doc["urdf"] = str((RIGID.parent / doc["urdf"]).resolve())
    path.write_text(yaml.safe_dump(doc))
    assert BodyModel.load(path).imus[0].time_offset_s == -0.004
    for entry in imus.values():
        entry["time_offset_s"] = 7.0
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(ModelError, match="time_offset_s = 7 s is beyond"):
        BodyModel.load(path)


def test_calibration_node_finds_the_offsets_in_its_movement_window(rigid, ros, tmp_path: Path) -> None:
    import ros_harness

    from biomech_ekf.nodes.calibration_node import CalibrationNode

    model, session, late = rigid
    out = tmp_path / "node_calibration.yaml"
    params = dict(
        model_file=str(RIGID), output_file=str(out), duration_s=2.0, functional_duration_s=5.0, time_offsets=True
    )
    node = ros.add(CalibrationNode(parameter_overrides=ros_harness.overrides(params), context=ros.context), spin=False)
    measurements = sorted([*session.marker_frames, *late], key=lambda m: m.stamp_s)
    for m in measurements:
        if m.stamp_s <= 2.05:
            node.add(m)
    node._on_timer()  # the still window: static calibration, then a movement window opens
    assert node._movement is not None
    for m in measurements:
        if m.stamp_s >= MOVING[0]:
            node.add(m)
    node._on_timer()
    success, message = node._outcome
    assert success, message
    assert re.search(r"clock: time offset -(6\.[5-9]|7\.[0-4]) ms", message)
    entry = load_calibration(out, model).imus[0]
    assert abs(entry.time_offset_s + IMU_LATE_S) < 0.5e-3
