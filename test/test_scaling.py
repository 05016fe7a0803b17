"""Subject model from a static trial: segment lengths of a simulated subject, hip regressions, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from biomech_ekf.cli.main import main
from biomech_ekf.lab_import.records import LabFileError
from biomech_ekf.lab_import.scaling import hip_centres, read_marker_map, scale_from_bag
from biomech_ekf.model import full_body as fb
from biomech_ekf.model.body_model import BodyModel

ROOT = Path(__file__).resolve().parents[1]
PIG_MAP = ROOT / "config" / "marker_maps" / "plug_in_gait_full_body.yaml"
OPENSIM_MAP = ROOT / "config" / "marker_maps" / "opensim_gait10dof.yaml"
DATA = ROOT.parent / "shared" / "data" / "opensim_gait10dof"
MASS, HEIGHT = 62.0, 1.62
POSE = {
    "pelvis_rz": 0.7,
    "l_hip_flexion": 0.08,
    "r_hip_adduction": 0.04,
    "l_knee_flexion": 0.10,
    "r_knee_flexion": 0.05,
    "l_ankle_dorsiflexion": 0.05,
    "l_elbow_flexion": 0.30,
}


@pytest.fixture(scope="module")
def simulated_static(tmp_path_factory: pytest.TempPathFactory) -> tuple[BodyModel, Path, np.ndarray]:
    """A still standing pose (not the neutral one) of a 1.62 m subject, 0.5 mm marker noise."""
    from biomech_ekf.simulation.bag_export import write_session_bag
    from biomech_ekf.simulation.session import SimulationConfig, simulate_session

    d = tmp_path_factory.mktemp("static")
    (d / "subject.yaml").write_text(f"name: s\ntemplate: full_body\nsubject: {{mass_kg: {MASS}, height_m: {HEIGHT}}}\n")
    model = BodyModel.load(d / "subject.yaml")
    config = SimulationConfig(
        duration_s=1.0,
        still_s=5.0,
        marker_noise_m=0.0005,
        dropout_probability=0.0,
        include_cluster_markers=False,
        start_pose=POSE,
        seed=3,
    )
    session = simulate_session(model, config)
    write_session_bag(session, model, d / "bag")
    return model, d / "bag", session.marker_truth.z[0]


def _joint_positions(model: BodyModel, z: np.ndarray, joints: list[str]) -> dict[str, np.ndarray]:
    data = model.create_data()
    pin.forwardKinematics(model.pin_model, data, model.q_from_z(z))
    return {j: data.oMi[model.pin_model.getJointId(j)].translation.copy() for j in joints}


def test_scaling_recovers_segment_lengths(simulated_static, tmp_path: Path) -> None:
    model, bag, z = simulated_static
    result = scale_from_bag(bag, PIG_MAP, mass_kg=MASS, height_m=HEIGHT, out_dir=tmp_path / "model")
    geo = fb.geometry(HEIGHT)
    for side in "lr":
        assert result.lengths_m[f"{side}_thigh"] == pytest.approx(geo.thigh, abs=0.002)
        # the malleoli's mid-point is 0.3 % of stature above the template's ankle centre
        assert result.lengths_m[f"{side}_shank"] == pytest.approx(geo.shank - 0.003 * HEIGHT, abs=0.002)
        assert result.lengths_m[f"{side}_upper_arm"] == pytest.approx(geo.upper_arm, abs=0.003)
        assert result.lengths_m[f"{side}_forearm"] == pytest.approx(geo.forearm, abs=0.003)
    truth = _joint_positions(model, z, ["l_hip_flexion", "r_hip_flexion", "l_knee_flexion", "r_knee_flexion"])
    for side in "lr":
        np.testing.assert_allclose(result.joint_centres_m[f"{side}_hip"], truth[f"{side}_hip_flexion"], atol=0.002)
        np.testing.assert_allclose(result.joint_centres_m[f"{side}_knee"], truth[f"{side}_knee_flexion"], atol=0.002)
    scaled = BodyModel.load(result.model_file)
    assert scaled.n == model.n and set(scaled.segments) == set(model.segments)
    assert all(m.position_m is not None for m in scaled.markers) and len(scaled.markers) == 47
    assert sum(scaled.pin_model.inertias[j].mass for j in range(scaled.pin_model.njoints)) == pytest.approx(MASS)
    assert result.static_rms_mm < 0.5  # every marker placed from this pose


def test_scaled_model_tracks_the_static_pose(simulated_static, tmp_path: Path) -> None:
    """IK on the static markers with the scaled model finds the simulated knee angles."""
    from biomech_ekf.estimation.initialisation import solve_ik
    from biomech_ekf.lab_import.scaling import mean_static_markers
    from biomech_ekf.observation.measurement_model import MeasurementModel

    _, bag, _ = simulated_static
    result = scale_from_bag(bag, PIG_MAP, mass_kg=MASS, height_m=HEIGHT, out_dir=tmp_path / "model")
    scaled = BodyModel.load(result.model_file)
    static = mean_static_markers(bag)
    mm = MeasurementModel(scaled)
    idx = np.arange(len(scaled.markers))
    ik = solve_ik(scaled, mm, idx, np.array([static[m.label] for m in scaled.markers]))
    for joint in ("l_knee_flexion", "r_knee_flexion", "l_elbow_flexion"):
        assert ik.z[scaled.coordinate_index(joint)] == pytest.approx(POSE[joint], abs=np.radians(1.0))


def test_hip_regressions_by_hand() -> None:
    """A pelvis with PW = 0.24 m, PD = 0.16 m, upright, facing +X."""
    r_asis, l_asis, sacrum = np.array([0.0, -0.12, 1.0]), np.array([0.0, 0.12, 1.0]), np.array([-0.16, 0.0, 1.0])
    hips, rotation, dims = hip_centres(r_asis, l_asis, sacrum, "harrington2007")
    np.testing.assert_allclose(rotation, np.eye(3), atol=1e-12)
    assert dims == pytest.approx({"pelvis_width_m": 0.24, "pelvis_depth_m": 0.16})
    # Harrington: x = -(0.24 PD + 9.9 mm), lateral 0.33 PW + 7.3 mm, z = -(0.30 PW + 10.9 mm)
    np.testing.assert_allclose(hips["r"], [-(0.0384 + 0.0099), -(0.0792 + 0.0073), 1.0 - (0.072 + 0.0109)], atol=1e-12)
    np.testing.assert_allclose(hips["l"], [-(0.0384 + 0.0099), 0.0792 + 0.0073, 1.0 - (0.072 + 0.0109)], atol=1e-12)
    hips, _, _ = hip_centres(r_asis, l_asis, sacrum, "bell1990")
    np.testing.assert_allclose(hips["l"], [-0.19 * 0.24, 0.36 * 0.24, 1.0 - 0.30 * 0.24], atol=1e-12)
    hips, _, _ = hip_centres(r_asis, l_asis, sacrum, "given", given_mm=(98.0, 99.0, 86.0))
    np.testing.assert_allclose(hips["r"], [-0.098, -0.086, 1.0 - 0.099], atol=1e-12)
    np.testing.assert_allclose(hips["l"], [-0.098, 0.086, 1.0 - 0.099], atol=1e-12)
    # turned with the pelvis: facing +Y, the posterior offset points to -Y
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    hips, rotation, _ = hip_centres(turn @ r_asis, turn @ l_asis, turn @ sacrum, "given", given_mm=(98.0, 99.0, 86.0))
    np.testing.assert_allclose(rotation, turn, atol=1e-12)
    np.testing.assert_allclose(hips["l"], [-0.086, -0.098, 1.0 - 0.099], atol=1e-12)


def test_marker_map_errors(tmp_path: Path, simulated_static) -> None:
    text = PIG_MAP.read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("  LHEE: l_foot", "  LHEE: l_heel"))
    with pytest.raises(LabFileError, match=r"segments \['l_heel'\] are not full-body segments"):
        read_marker_map(bad)
    bad.write_text(text.replace("  l_toe: LTOE\n", ""))
    with pytest.raises(LabFileError, match=r"landmarks \['l_toe'\] are missing"):
        read_marker_map(bad)
    bad.write_text(text.replace("hip_regression: bell1990", "hip_regression: davis"))
    with pytest.raises(LabFileError, match="hip_regression 'davis' is unknown"):
        read_marker_map(bad)
    bad.write_text(text.replace("hip_regression: bell1990", "hip_regression: given"))
    with pytest.raises(LabFileError, match="hip_regression: given needs hip_centre_mm"):
        read_marker_map(bad)
    given = "hip_regression: given\nhip_centre_mm: {posterior: 98, inferior: 99, lateral: 86}"
    bad.write_text(text.replace("hip_regression: bell1990", given))
    assert read_marker_map(bad).hip_centre_mm == (98.0, 99.0, 86.0)
    assert "given offsets (98.0 mm posterior" in read_marker_map(bad).hip_method
    bad.write_text(text.replace("hip_regression: bell1990", given.replace("86", "-86")))
    with pytest.raises(LabFileError, match="must be positive millimetres"):
        read_marker_map(bad)
    bad.write_text(text.replace("hip_regression: bell1990", given.replace("given", "bell1990")))
    with pytest.raises(LabFileError, match="hip_centre_mm is given but hip_regression is 'bell1990'"):
        read_marker_map(bad)
    # a landmark the static trial does not show: one line, exit 2
    _, bag, _ = simulated_static
    bad.write_text(
        text.replace("  r_heel: RHEE", "  r_heel: RHEE2").replace("  RHEE: r_foot", "  RHEE: r_foot\n  RHEE2: r_foot")
    )
    assert main(["scale", str(bag), "--markers", str(bad), "--mass", "62", "--out", str(tmp_path / "m")]) == 2
    assert main(["scale", str(bag), "--markers", str(PIG_MAP), "--mass", "6200", "--out", str(tmp_path / "m")]) == 2


@pytest.mark.skipif(not DATA.is_dir(), reason="OpenSim example data not present (../shared/data/opensim_gait10dof)")
def test_opensim_static_scales(tmp_path: Path) -> None:
    from biomech_ekf.lab_import import import_files

    bag, _ = import_files([DATA / "subject01_static.trc"], tmp_path / "static")
    result = scale_from_bag(bag, OPENSIM_MAP, mass_kg=72.6, out_dir=tmp_path / "model")
    assert 1.6 < result.height_m < 1.9
    for side in "lr":  # OpenSim's scaled model: femur 0.435 m (its hip centre), tibia 0.425 m
        assert 0.40 < result.lengths_m[f"{side}_thigh"] < 0.48
        assert 0.40 < result.lengths_m[f"{side}_shank"] < 0.46
    assert len(result.placed) == 39 and result.static_rms_mm < 0.5  # 49 less the 10 untracked shoulder/arm ones
    model = BodyModel.load(result.model_file)
    assert {"R.Knee.Med", "L.Ankle.Lat", "Top.Head"} <= set(model.marker_labels)
    assert "R.Acromium" not in model.marker_labels and "r_upper_arm" not in model.segments  # no arms, as OpenSim's
    assert "R.Acromium" in model.untracked_marker_labels and len(model.untracked_marker_labels) == 10  # not warned
    total = sum(model.pin_model.inertias[j].mass for j in range(model.pin_model.njoints))
    assert total == pytest.approx(72.6)  # the arms' mass is in the torso


def test_scale_neutral_stance_flag(simulated_static, tmp_path: Path) -> None:
    """``scale --neutral-stance``: the markers are placed in the neutral stance's segment frames, so
    IK on the static trial then reads that stance (all joints ≈ 0), here where the subject in fact
    stood with a bent knee and elbow: the flag is what it says, and wrong for a subject who stood otherwise."""
    from biomech_ekf.estimation.initialisation import solve_ik
    from biomech_ekf.lab_import.scaling import mean_static_markers
    from biomech_ekf.observation.measurement_model import MeasurementModel

    _, bag, _ = simulated_static
    out = tmp_path / "neutral"
    args = ["scale", str(bag), "--markers", str(PIG_MAP), "--mass", str(MASS), "--height", str(HEIGHT)]
    assert main([*args, "--out", str(out), "--neutral-stance"]) == 0
    scaled = BodyModel.load(out / "subject.yaml")
    static = mean_static_markers(bag)
    ik = solve_ik(
        scaled,
        MeasurementModel(scaled),
        np.arange(len(scaled.markers)),
        np.array([static[m.label] for m in scaled.markers]),
    )
    for joint in ("l_knee_flexion", "l_elbow_flexion"):  # 5.7° and 17° in the trial
        assert ik.z[scaled.coordinate_index(joint)] == pytest.approx(0.0, abs=np.radians(0.5))
