"""Smoke tests of the benchmark baselines (fast; need neither biorbd nor the BROAD data)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from biomech_ekf.bench.baselines import (
    fill_gaps,
    lowpass_derivatives,
    marker_array,
    per_frame_ik,
    standard_pipeline,
)
from biomech_ekf.bench.biorbd_baseline import biomod_text
from biomech_ekf.bench.broad import broad_model, default_broad_dir, gap_schedule, pose_errors, trial_measurements
from biomech_ekf.bench.experiments import minimal_marker_labels, reduce_frames
from biomech_ekf.evaluation import TimeSeries, score
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel
from biomech_ekf.simulation.session import SimulationConfig, simulate_session

MODELS = Path(__file__).resolve().parents[1] / "config" / "models"


@pytest.fixture(scope="module")
def leg() -> BodyModel:
    return BodyModel.load(MODELS / "leg" / "leg.yaml")


def test_butterworth_and_differences_recover_a_sinusoid() -> None:
    t = np.arange(0.0, 4.0, 0.01)
    w = 2.0 * np.pi * 1.0
    z = np.column_stack([0.3 * np.sin(w * t), 0.1 * np.cos(2 * w * t)])
    zf, zd, zdd = lowpass_derivatives(t, z, cutoff_hz=6.0)
    inner = (t > 0.5) & (t < 3.5)
    true_zd = np.column_stack([0.3 * w * np.cos(w * t), -0.2 * w * np.sin(2 * w * t)])
    true_zdd = np.column_stack([-0.3 * w**2 * np.sin(w * t), -0.4 * w**2 * np.cos(2 * w * t)])
    # filtfilt of a 2nd-order Butterworth: gain |H|² = 1 / (1 + (f / fc)⁴), no phase lag
    gain = 1.0 / (1.0 + (np.array([1.0, 2.0]) / 6.0) ** 4)
    for estimate, truth in ((zf, z), (zd, true_zd), (zdd, true_zdd)):
        error = np.sqrt(np.mean((estimate[inner] - gain * truth[inner]) ** 2, axis=0))
        assert np.all(error < 0.006 * np.abs(truth).max(axis=0))  # central differences: ≤ (2ωh)²/12
    # 4th-order zero lag: a 12 Hz component (twice the cutoff) is attenuated to ~1/(1+2⁴) = 6 %
    noise = 0.01 * np.sin(2 * np.pi * 12.0 * t)
    filtered, _, _ = lowpass_derivatives(t, noise[:, None])
    assert np.abs(filtered[inner, 0]).max() < 0.08 * 0.01


def test_fill_gaps_interpolates_linearly() -> None:
    t = np.arange(10.0)
    z = np.column_stack([t * 2.0, np.ones(10)])
    known = np.ones_like(z, dtype=bool)
    known[3:6, 0] = False
    z_bad = z.copy()
    z_bad[3:6, 0] = 99.0
    assert np.allclose(fill_gaps(t, z_bad, known), z)


def test_standard_pipeline_on_a_clean_leg_session(leg: BodyModel) -> None:
    config = SimulationConfig(
        duration_s=3.0,
        seed=2,
        marker_noise_m=0.0,
        dropout_probability=0.0,
        still_s=0.3,
        onset_s=0.3,
        include_cluster_markers=False,
        gaps=(("r_foot", 2.0, 0.3),),
    )
    session = simulate_session(leg, config)
    times, markers = marker_array(leg, session.marker_frames)
    assert markers.shape == (len(times), len(leg.markers), 3)
    _, known = per_frame_ik(leg, markers)
    ankle = leg.segment_coordinates("r_foot")
    in_gap = (times >= 2.0) & (times < 2.3)
    assert not known[in_gap][:, ankle].any()  # the foot's coordinates are a gap, filled later
    assert known[~in_gap].all()

    series = standard_pipeline(leg, session.marker_frames)
    truth_series = session.truth_series()
    inner = (series.times_s > 0.3) & (series.times_s < 2.7)
    visible = inner & ~((series.times_s > 1.9) & (series.times_s < 2.4))
    result = score(series, truth_series, leg.coordinate_kinds, leg.coordinate_groups, mask=visible)
    assert result.overall("position") < 0.5  # deg: 6 Hz smoothing of the gait only
    assert result.overall("velocity") < 10.0
    assert np.isfinite(series.effort).all()


def test_biomod_text_has_every_dof_and_marker(leg: BodyModel) -> None:
    text, names = biomod_text(leg)
    dofs = sum(
        len(line.split()[1]) for line in text.splitlines() if line.strip().startswith(("translations", "rotations"))
    )
    assert dofs == leg.n
    assert text.count("endmarker") == len(leg.placed_markers())
    assert names[0] == "pelvis"
    assert "translations xyz" in text and "rotations zxy" in text  # the root chain, one segment


def test_biomod_reproduces_our_markers_when_biorbd_is_there(leg: BodyModel) -> None:
    pytest.importorskip("biorbd")
    from biomech_ekf.bench.biorbd_baseline import load_biorbd_model

    assert load_biorbd_model(leg).max_marker_error_m < 1e-6


def test_minimal_marker_set_and_reduced_frames(leg: BodyModel) -> None:
    labels = minimal_marker_labels(leg)
    segments = [leg.markers[leg.marker_index[label]].segment for label in labels]
    assert segments.count("pelvis") == sum(m.segment == "pelvis" for m in leg.placed_markers())
    assert all(segments.count(s) == 1 for s in set(segments) - {"pelvis"})
    session = simulate_session(leg, SimulationConfig(duration_s=0.2, include_cluster_markers=False))
    frames = reduce_frames(session.marker_frames, labels, from_s=0.1)
    assert len(frames[0].labels) == len(session.marker_frames[0].labels)
    assert set(frames[-1].labels) == set(labels)


def test_broad_virtual_markers_follow_the_optical_pose(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("BIOMECH_EKF_BROAD_DIR", "/nonexistent/broad")
    assert default_broad_dir() == Path("/nonexistent/broad")
    model = broad_model()
    assert np.allclose(model.imus[0].rotation, np.eye(3)) and np.allclose(model.imus[0].position_m, 0.0)
    rate, n = 285.714, 600
    t = np.arange(n) / rate
    angle = 0.5 * np.sin(t)
    quat = np.column_stack([np.cos(angle / 2), np.zeros(n), np.zeros(n), np.sin(angle / 2)])  # w, x, y, z about z
    trial = {
        "rate": rate,
        "imu_gyr": np.zeros((n, 3)),
        "imu_acc": np.tile([0.0, 0.0, 9.81], (n, 1)),
        "opt_quat": quat,
        "opt_pos": np.column_stack([t, np.zeros(n), np.ones(n)]),
        "movement": (t > 0.5).astype(float),
    }
    gaps = gap_schedule(t, trial["movement"], (0.3,), 0.2)
    assert gaps and all(e - s == pytest.approx(0.3) for _, s, e in gaps)
    frames, imus, t_m, rotations, positions = trial_measurements(trial, model, gaps, noise_m=0.0)
    assert len(imus) == n and len(frames) == len(t_m)
    mm = MeasurementModel(model)
    k = 10
    z = np.zeros(model.n)
    z[:3] = positions[k]
    z[3] = angle[3 * k]
    mm.update(z, np.zeros(model.n), np.zeros(model.n))
    assert np.allclose(frames[k].positions_m, mm.marker_positions(), atol=1e-9)
    in_gap = [f for f in frames if any(s <= f.stamp_s < e for _, s, e in gaps)]
    assert in_gap and all(np.isnan(f.positions_m).all() for f in in_gap)
    series = TimeSeries(t_m[:1], model.coordinate_names, z[None], z[None] * 0, z[None] * 0, z[None] * 0)
    angle_error, distance = pose_errors(model, series, rotations[k : k + 1], positions[k : k + 1])
    assert angle_error[0] < 1e-6 and distance[0] < 1e-6
    assert pin.Quaternion(quat[0, 0], 0, 0, quat[0, 3]).norm() == pytest.approx(1.0)
