"""The body models: the full-body template, the leg and rigid-body files, loader errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from biomech_ekf.cli.export_model import export_model
from biomech_ekf.errors import ModelError
from biomech_ekf.model import anthropometry as anth
from biomech_ekf.model.body_model import BodyModel, read_model_description
from biomech_ekf.model.full_body import SEGMENTS, geometry
from biomech_ekf.model.templates import build_template

MODELS = Path(__file__).resolve().parents[1] / "config" / "models"
RIGID_URDF = MODELS / "rigid_body" / "rigid_body.urdf"
MASS, HEIGHT = 75.0, 1.75


@pytest.fixture(scope="module")
def full_body() -> BodyModel:
    return BodyModel.load(MODELS / "full_body.yaml")


@pytest.fixture(scope="module")
def leg() -> BodyModel:
    return BodyModel.load(MODELS / "leg" / "leg.yaml")


def _posed(model: BodyModel, **angles: float) -> tuple[pin.Data, dict[str, np.ndarray]]:
    """Forward kinematics at the neutral pose with some coordinates set; world marker positions."""
    z = model.neutral_z()
    for name, value in angles.items():
        z[model.coordinate_index(name)] = value
    data = model.create_data()
    pin.framesForwardKinematics(model.pin_model, data, model.q_from_z(z))
    markers = {m.label: data.oMf[model.segments[m.segment]].act(m.position_m) for m in model.placed_markers()}
    return data, markers


def _origin(model: BodyModel, data: pin.Data, segment: str) -> np.ndarray:
    return data.oMf[model.segments[segment]].translation.copy()


def _second_singular_value(points: list[np.ndarray]) -> float:
    centred = np.array(points) - np.mean(points, axis=0)
    return float(np.linalg.svd(centred, compute_uv=False)[1])


# ---------------------------------------------------------------------- full body
def test_full_body_counts(full_body: BodyModel) -> None:
    assert full_body.n == 34
    assert set(full_body.segments) == set(SEGMENTS) and len(full_body.segments) == 13
    assert len(full_body.markers) >= 39
    assert len(full_body.imus) == 13
    assert len(set(full_body.coordinate_names)) == 34
    assert full_body.coordinate_groups.count("root_translation") == 3
    assert full_body.coordinate_groups.count("root_rotation") == 3
    for name in (
        "pelvis_tx",
        "pelvis_rz",
        "lumbar_flexion",
        "neck_rotation",
        "l_hip_flexion",
        "r_hip_adduction",
        "l_knee_flexion",
        "r_ankle_inversion",
        "l_shoulder_abduction",
        "r_elbow_pronation",
    ):
        assert name in full_body.coordinate_names
    standard = (
        "LFHD RFHD LBHD RBHD C7 T10 CLAV STRN RBAK LSHO RSHO LUPA RUPA LELB RELB LFRM RFRM LWRA RWRA LWRB "
        "RWRB LFIN RFIN LASI RASI LPSI RPSI LTHI RTHI LKNE RKNE LTIB RTIB LANK RANK LHEE RHEE LTOE RTOE"
    )
    assert set(standard.split()) <= set(full_body.marker_labels)


def test_full_body_masses_sum_to_the_subject_mass(full_body: BodyModel) -> None:
    model = full_body.pin_model
    total = sum(model.inertias[j].mass for j in range(model.njoints))
    assert abs(total - MASS) <= 1e-9 * MASS
    other = BodyModel(build_template("full_body", mass_kg=58.3, height_m=1.62, source="t"))
    total = sum(other.pin_model.inertias[j].mass for j in range(other.pin_model.njoints))
    assert abs(total - 58.3) <= 1e-9 * 58.3


def test_gravity_on_the_vertical_root_coordinate_is_the_body_weight(full_body: BodyModel) -> None:
    model = full_body.pin_model
    q = full_body.q_from_z(full_body.neutral_z())
    tau = pin.rnea(model, model.createData(), q, np.zeros(model.nv), np.zeros(model.nv))
    assert tau[full_body.coordinate_index("pelvis_tz")] == pytest.approx(MASS * 9.81, rel=1e-9)
    assert abs(tau[full_body.coordinate_index("pelvis_tx")]) < 1e-9
    assert abs(tau[full_body.coordinate_index("pelvis_ty")]) < 1e-9


def test_every_segment_carries_three_non_collinear_markers(full_body: BodyModel) -> None:
    for segment in full_body.segments:
        points = [m.position_m for m in full_body.markers if m.segment == segment]
        assert len(points) >= 3, segment
        assert _second_singular_value(points) > 0.01, segment


def test_imus_one_per_segment_with_distinct_orientations_and_clusters(full_body: BodyModel) -> None:
    assert sorted(s.segment for s in full_body.imus) == sorted(SEGMENTS)
    rotations = []
    for spec in full_body.imus:
        assert spec.name == f"{spec.segment}_imu" and spec.frame_id == spec.name
        assert np.linalg.norm(spec.rotation - np.eye(3)) > 0.1, spec.name
        assert np.linalg.norm(spec.position_m) > 0.01, spec.name
        assert sorted(spec.cluster_m) == [f"{spec.name}_c{i}" for i in (1, 2, 3)]
        assert _second_singular_value(list(spec.cluster_m.values())) > 0.01
        rotations.append(spec.rotation)
    for i, a in enumerate(rotations):
        for b in rotations[i + 1 :]:
            assert np.linalg.norm(a - b) > 0.1


def test_neutral_pose_stands_on_the_ground_with_the_head_at_the_stature(full_body: BodyModel) -> None:
    geo = geometry(HEIGHT)
    data, markers = _posed(full_body)
    for side in "lr":
        assert _origin(full_body, data, f"{side}_foot")[2] - geo.ankle_height == pytest.approx(0.0, abs=1e-9)
    for label in ("LHEE", "RHEE", "LTOE", "RTOE", "LMT5", "RMT5"):
        assert 0.0 < markers[label][2] < 0.05, label
    head_top = _origin(full_body, data, "head")[2] + geo.head
    assert head_top == pytest.approx(HEIGHT, abs=0.01)
    heights = np.array([p[2] for p in markers.values()])
    assert heights.min() > 0.0 and heights.max() < HEIGHT
    com = pin.centerOfMass(full_body.pin_model, data, full_body.q_from_z(full_body.neutral_z()))
    assert 0.53 * HEIGHT < com[2] < 0.59 * HEIGHT  # whole-body CoM at ~56 % of stature
    assert abs(com[1]) < 1e-9


def test_sign_conventions(full_body: BodyModel) -> None:
    """Positive angles are the documented clinical motions, left and right alike."""
    base, _ = _posed(full_body)
    for side, lateral in (("l", 1.0), ("r", -1.0)):
        knee0 = _origin(full_body, base, f"{side}_shank")
        data, m = _posed(full_body, **{f"{side}_hip_flexion": 0.5})
        assert _origin(full_body, data, f"{side}_shank")[0] > knee0[0] + 0.1  # knee forward
        data, m = _posed(full_body, **{f"{side}_hip_adduction": 0.3})
        assert lateral * (_origin(full_body, data, f"{side}_shank")[1] - knee0[1]) < -0.05  # knee medial
        data, m = _posed(full_body, **{f"{side}_knee_flexion": 0.8})
        assert _origin(full_body, data, f"{side}_foot")[0] < -0.2  # ankle backward
        data, m = _posed(full_body, **{f"{side}_ankle_dorsiflexion": 0.3})
        toe = f"{side.upper()}TOE"
        assert m[toe][2] > 0.06  # toes up
        data, m = _posed(full_body, **{f"{side}_ankle_inversion": 0.3})
        assert lateral * m[f"{side.upper()}MT5"][1] < lateral * _posed(full_body)[1][f"{side.upper()}MT5"][1]
        data, m = _posed(full_body, **{f"{side}_knee_flexion": 1.5, f"{side}_hip_rotation": 0.5})
        data0, _ = _posed(full_body, **{f"{side}_knee_flexion": 1.5})
        # internal rotation swings the flexed shank's ankle outwards
        assert (
            lateral * (_origin(full_body, data, f"{side}_foot")[1] - _origin(full_body, data0, f"{side}_foot")[1]) > 0.1
        )
        elbow0 = _origin(full_body, base, f"{side}_forearm")
        data, m = _posed(full_body, **{f"{side}_shoulder_flexion": 0.5})
        assert _origin(full_body, data, f"{side}_forearm")[0] > elbow0[0] + 0.1
        data, m = _posed(full_body, **{f"{side}_shoulder_abduction": 0.5})
        assert lateral * (_origin(full_body, data, f"{side}_forearm")[1] - elbow0[1]) > 0.1
        data, m = _posed(full_body, **{f"{side}_elbow_flexion": 1.0})
        assert m[f"{side.upper()}WRA"][0] > 0.2  # wrist forward
        data, m = _posed(full_body, **{f"{side}_elbow_pronation": 1.2})
        wra, wrb = m[f"{side.upper()}WRA"], m[f"{side.upper()}WRB"]
        assert lateral * (wra[1] - wrb[1]) < -0.03  # radial styloid crosses medially: palm backwards
    data, m = _posed(full_body, lumbar_flexion=0.5)
    assert m["C7"][0] > 0.1
    data, m = _posed(full_body, lumbar_bending=0.3, neck_rotation=0.5)
    assert m["C7"][1] > 0.1  # trunk bends to the left
    forehead = 0.5 * (m["LFHD"] + m["RFHD"]) - _origin(full_body, data, "head")
    assert forehead[1] > 0.04  # face turned to the left
    data, m = _posed(full_body, pelvis_ry=0.2)
    assert m["LASI"][2] < _posed(full_body)[1]["LASI"][2]  # anterior tilt drops the ASIS


def test_joint_limits_hold_a_gait_cycle(full_body: BodyModel) -> None:
    gait = {
        "hip_flexion": (-0.35, 0.6),
        "hip_adduction": (-0.2, 0.2),
        "hip_rotation": (-0.3, 0.3),
        "knee_flexion": (0.0, 1.3),
        "ankle_dorsiflexion": (-0.45, 0.3),
        "ankle_inversion": (-0.2, 0.3),
        "shoulder_flexion": (-0.6, 0.6),
        "elbow_flexion": (0.0, 1.4),
    }
    for side in "lr":
        for motion, (lo, hi) in gait.items():
            i = full_body.coordinate_index(f"{side}_{motion}")
            assert full_body.lower_limits[i] < lo and hi < full_body.upper_limits[i], motion
    i = full_body.coordinate_index("pelvis_rz")
    assert full_body.coordinate_kinds[i] == "continuous"


def test_anthropometry_partition_and_lumping() -> None:
    assert anth.mass_fraction_sum() == pytest.approx(1.0, abs=1e-3)
    scaled = anth.scale_segments(80.0, 1.80)
    total = sum(scaled[name].mass_kg * count for name, count in anth.BODY_PARTITION.items())
    assert total == pytest.approx(80.0, rel=1e-12)
    thigh = scaled["thigh"]
    assert thigh.length_m == pytest.approx(0.4222 / 1.741 * 1.80)
    assert thigh.com_m == pytest.approx(0.4095 * thigh.length_m)
    assert thigh.inertia_kgm2[2] == pytest.approx(thigh.mass_kg * (0.149 * thigh.length_m) ** 2)
    # two halves of a rod lumped end to end: the whole rod
    half = anth.ScaledSegment("half", 1.0, 0.5, 0.25, (1.0 / 48, 1.0 / 48, 0.0))
    rod = anth.combine("rod", [(half, 0.0, False), (half, 0.5, False)])
    assert (rod.mass_kg, rod.length_m, rod.com_m) == pytest.approx((2.0, 1.0, 0.5))
    assert rod.inertia_kgm2[0] == pytest.approx(2.0 / 12)


def test_shipped_urdf_is_the_template_at_the_default_subject() -> None:
    """config/models/full_body/full_body.urdf must be re-exported when the template changes."""
    description = read_model_description(MODELS / "full_body.yaml")
    shipped = (MODELS / "full_body" / "full_body.urdf").read_text(encoding="utf-8")
    assert shipped == description.urdf_xml


# ---------------------------------------------------------------------- other models
def test_rigid_body_and_leg_load(rigid_body_model: BodyModel, leg: BodyModel, full_body: BodyModel) -> None:
    assert rigid_body_model.n == 6 and list(rigid_body_model.segments) == ["body"]
    assert leg.n == 12
    assert set(leg.segments) == {"pelvis", "r_thigh", "r_shank", "r_foot"}
    assert set(leg.coordinate_names) <= set(full_body.coordinate_names)
    assert len(leg.imus) == 4
    for segment in leg.segments:
        points = [m.position_m for m in leg.markers if m.segment == segment]
        assert len(points) >= 3 and _second_singular_value(points) > 0.01, segment
    model = leg.pin_model
    tau = pin.rnea(model, model.createData(), leg.q_from_z(leg.neutral_z()), np.zeros(12), np.zeros(12))
    leg_mass = sum(model.inertias[j].mass for j in range(model.njoints))
    assert tau[leg.coordinate_index("pelvis_tz")] == pytest.approx(leg_mass * 9.81)


@pytest.mark.parametrize("which", ["rigid_body_model", "full_body"])
def test_continuous_joint_maps(which: str, request: pytest.FixtureRequest) -> None:
    model: BodyModel = request.getfixturevalue(which)
    continuous = [i for i, kind in enumerate(model.coordinate_kinds) if kind == "continuous"]
    assert continuous
    rng = np.random.default_rng(3)
    z = rng.uniform(-3.0, 3.0, model.n)
    q = model.q_from_z(z)
    assert q.size == model.pin_model.nq == model.n + len(continuous)
    assert pin.isNormalized(model.pin_model, q)
    np.testing.assert_allclose(model.z_from_q(q), z, atol=1e-12)
    for i in continuous:
        idx_q = next(
            model.pin_model.joints[j].idx_q
            for j in range(1, model.pin_model.njoints)
            if model.pin_model.joints[j].idx_v == i
        )
        assert (q[idx_q], q[idx_q + 1]) == pytest.approx((math.cos(z[i]), math.sin(z[i])))
    z[continuous[0]] = 3.5  # beyond π: comes back wrapped
    back = model.z_from_q(model.q_from_z(z))
    assert back[continuous[0]] == pytest.approx(3.5 - 2 * math.pi)


def test_export_writes_a_loadable_file_based_model(tmp_path: Path, full_body: BodyModel) -> None:
    paths = export_model(MODELS / "full_body.yaml", tmp_path / "out")
    assert [p.name for p in paths] == ["full_body.urdf", "markers.yaml", "imus.yaml", "full_body.yaml"]
    again = BodyModel.load(paths[-1])  # the model file written beside the URDF
    assert again.name == full_body.name
    assert again.coordinate_names == full_body.coordinate_names
    assert again.marker_labels == full_body.marker_labels and again.imu_names == full_body.imu_names
    for a, b in zip(again.markers, full_body.markers, strict=True):
        np.testing.assert_allclose(a.position_m, b.position_m, atol=1e-6)
    for a, b in zip(again.imus, full_body.imus, strict=True):
        np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-8)
        assert a.cluster_m.keys() == b.cluster_m.keys()


# ---------------------------------------------------------------------- bad files
def _model_file(tmp_path: Path, text: str, urdf: str | None = None) -> Path:
    if urdf is not None:
        (tmp_path / "body.urdf").write_text(urdf, encoding="utf-8")
    path = tmp_path / "model.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def _raises(path: Path, *fragments: str) -> str:
    with pytest.raises(ModelError) as info:
        BodyModel.load(path)
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, message
    return message


def _one_joint_urdf(kind: str) -> str:
    return (
        '<robot name="bad"><link name="world"/><link name="body"><inertial><mass value="1"/>'
        '<inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>'
        f'<joint name="free_root" type="{kind}"><parent link="world"/><child link="body"/>'
        '<axis xyz="0 0 1"/></joint></robot>'
    )


def test_missing_model_file(tmp_path: Path) -> None:
    _raises(tmp_path / "nowhere.yaml", str(tmp_path / "nowhere.yaml"), "does not exist")


def test_missing_urdf(tmp_path: Path) -> None:
    path = _model_file(tmp_path, "urdf: missing.urdf\n")
    _raises(path, str(path), "missing.urdf")


def test_marker_on_an_unknown_link(tmp_path: Path) -> None:
    text = "urdf: body.urdf\nmarkers:\n  M1: {segment: femur, position_m: [0, 0, 0]}\n"
    path = _model_file(tmp_path, text, RIGID_URDF.read_text(encoding="utf-8"))
    _raises(path, str(path), "marker 'M1'", "femur")


def test_duplicate_marker_label_in_a_marker_file(tmp_path: Path) -> None:
    path = _model_file(tmp_path, "urdf: body.urdf\nmarkers: markers.yaml\n", RIGID_URDF.read_text(encoding="utf-8"))
    markers = tmp_path / "markers.yaml"
    markers.write_text(
        "M1: {segment: body, position_m: [0.1, 0, 0]}\nM2: {segment: body, position_m: [0, 0.1, 0]}\n"
        "M1: {segment: body, position_m: [0, 0, 0.1]}\n",
        encoding="utf-8",
    )
    _raises(path, str(markers), "'M1'", "twice")


def test_non_finite_marker_position(tmp_path: Path) -> None:
    text = "urdf: body.urdf\nmarkers:\n  M1: {segment: body, position_m: [.nan, 0, 0]}\n"
    path = _model_file(tmp_path, text, RIGID_URDF.read_text(encoding="utf-8"))
    _raises(path, str(path), "marker 'M1'", "non-finite")


@pytest.mark.parametrize("kind", ["floating", "planar"])
def test_unsupported_joint_type(tmp_path: Path, kind: str) -> None:
    path = _model_file(tmp_path, "urdf: body.urdf\n", _one_joint_urdf(kind))
    _raises(path, str(path), "joint 'free_root'", "does not support")


def test_imu_on_a_massless_helper_link(tmp_path: Path) -> None:
    text = "urdf: body.urdf\nimus:\n  hip_imu: {segment: root_tx_link, position_m: [0, 0, 0]}\n"
    path = _model_file(tmp_path, text, RIGID_URDF.read_text(encoding="utf-8"))
    _raises(path, str(path), "IMU 'hip_imu'", "root_tx_link", "massless")


def test_unknown_template(tmp_path: Path) -> None:
    path = _model_file(tmp_path, "template: skeleton\nsubject: {mass_kg: 70, height_m: 1.7}\n")
    _raises(path, str(path), "'skeleton'", "full_body")


def test_mass_in_grams(tmp_path: Path) -> None:
    path = _model_file(tmp_path, "template: full_body\nsubject: {mass_kg: 75000, height_m: 1.75}\n")
    _raises(path, str(path), "mass_kg", "75000", "kg")


# ---------------------------------------------------------------------- root coordinates
def test_root_coordinates_follow_the_chain_not_a_tiny_helper_mass(tmp_path: Path) -> None:
    """A 1e-6 kg helper link in the root chain: the mass rule made the root rotations joints."""
    urdf = RIGID_URDF.read_text(encoding="utf-8").replace(
        '<link name="root_tz_link"/>',
        '<link name="root_tz_link"><inertial><mass value="1e-6"/>'
        '<inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/></inertial></link>',
    )
    path = _model_file(tmp_path, "urdf: body.urdf\n", urdf)
    with pytest.warns(UserWarning, match=r"root_rz, root_ry, root_rx are root coordinates .*root_tz' carries 1e-06 kg"):
        model = BodyModel.load(path)
    assert model.coordinate_groups == ("root_translation",) * 3 + ("root_rotation",) * 3


def test_shipped_models_get_their_root_without_a_warning(recwarn: pytest.WarningsRecorder) -> None:
    for model in (
        BodyModel.load(MODELS / "rigid_body" / "rigid_body.yaml"),
        BodyModel.load(MODELS / "leg" / "leg.yaml"),
    ):
        assert model.coordinate_groups[:6] == ("root_translation",) * 3 + ("root_rotation",) * 3
        assert set(model.coordinate_groups[6:]) <= {"joint"}
    assert not [w for w in recwarn if issubclass(w.category, UserWarning)]


def test_a_tree_branching_at_the_universe_has_no_root(tmp_path: Path) -> None:
    body = '<inertial><mass value="1"/><inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial>'
    urdf = (
        f'<robot name="two"><link name="world"/><link name="a">{body}</link><link name="b">{body}</link>'
        '<joint name="ja" type="revolute"><parent link="world"/><child link="a"/><axis xyz="0 0 1"/>'
        '<limit lower="-3" upper="3" effort="1" velocity="1"/></joint>'
        '<joint name="jb" type="revolute"><parent link="world"/><child link="b"/><axis xyz="0 0 1"/>'
        '<limit lower="-3" upper="3" effort="1" velocity="1"/></joint></robot>'
    )
    path = _model_file(tmp_path, "urdf: body.urdf\n", urdf)
    with pytest.warns(UserWarning, match="ja, jb have no massive link above them but are joint coordinates"):
        model = BodyModel.load(path)
    assert model.coordinate_groups == ("joint", "joint")
