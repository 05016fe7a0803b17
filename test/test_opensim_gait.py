"""The real-gait comparison with OpenSim (skipped without the example data)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.bench.opensim_gait import default_data_dir, run_opensim_gait


def test_skips_without_data(tmp_path: Path) -> None:
    result = run_opensim_gait(tmp_path, data_dir=tmp_path / "nowhere")
    assert "skipped" in result and "not found" in result["skipped"]


@pytest.mark.skipif(not default_data_dir().is_dir(), reason="OpenSim example data not present")
def test_against_opensim(tmp_path: Path) -> None:
    """Knee angles and ankle moments meet the issue's targets; the rest stays near today's figures;
    with OpenSim's own hip centres the hip moments agree with OpenSim's ID (the model difference)."""
    result = run_opensim_gait(tmp_path)
    for method in ("ekf", "ekf_smoothed", "ik_butterworth"):
        joints = result[method]["joints"]
        for side in "rl":
            assert joints[f"{side}_knee_flexion"]["angle_rms_deg"] < 5.0
            assert joints[f"{side}_knee_flexion"]["angle_r"] > 0.95
            assert joints[f"{side}_ankle_dorsiflexion"]["moment_rms_nm_kg"] < 0.15
            assert joints[f"{side}_ankle_dorsiflexion"]["moment_r"] > 0.95
            assert joints[f"{side}_hip_flexion"]["angle_rms_deg"] < 6.5
            assert joints[f"{side}_hip_flexion"]["moment_rms_nm_kg"] < 0.3
    assert result["ekf"]["root_residual_force_pct_bw"]["rms"] < 20.0
    assert result["ekf_smoothed"]["root_residual_force_pct_bw"]["rms"] < 8.0
    given = result["opensim_hip_centres"]
    posterior, inferior, lateral = given["hip_centre_mm"]
    assert 85 < posterior < 105 and 90 < inferior < 110 and 75 < lateral < 95  # subject01.osim's
    for side in "rl":
        harrington = result["ik_butterworth"]["joints"][f"{side}_hip_flexion"]
        opensim_hips = given["ik_butterworth"]["joints"][f"{side}_hip_flexion"]
        assert harrington["moment_bias_nm_kg"] > 0.08  # Harrington's centre 37 mm further forward
        assert abs(opensim_hips["moment_bias_nm_kg"]) < 0.03
        assert opensim_hips["moment_rms_nm_kg"] < 0.1 and opensim_hips["moment_r"] > 0.95
        assert given["ekf_smoothed"]["joints"][f"{side}_hip_flexion"]["moment_rms_nm_kg"] < 0.15
        # OpenSim's translating knee: its generalised force brings the knee moments closer
        plain = result["ik_butterworth"]["joints"][f"{side}_knee_flexion"]
        with_term = result["ik_butterworth_knee"]["joints"][f"{side}_knee_flexion"]
        assert with_term["moment_rms_nm_kg"] < plain["moment_rms_nm_kg"] - 0.02
        assert with_term["moment_r"] > plain["moment_r"]
    assert Path(result["plot"]).is_file()


def test_opensim_hip_centre_from_a_model_file(tmp_path: Path) -> None:
    """Offsets from the mid-ASIS in the ASIS-sacrum frame, from a minimal .osim (X fwd, Y up, Z right)."""
    from biomech_ekf.bench.opensim_gait import opensim_hip_centre_mm

    def marker(name: str, xyz: str) -> str:
        return (
            f'<Marker name="{name}"><socket_parent_frame>/bodyset/pelvis</socket_parent_frame>'
            f"<location>{xyz}</location></Marker>"
        )

    def hip(side: str, xyz: str) -> str:
        return (
            f'<PinJoint name="hip_{side}"><frames><PhysicalOffsetFrame name="pelvis_offset">'
            f"<socket_parent>/bodyset/pelvis</socket_parent><translation>{xyz}</translation>"
            "</PhysicalOffsetFrame></frames></PinJoint>"
        )

    # the ASIS-sacrum line tilted 10° (ASIS lower): the offsets are read in that frame
    tilt = np.radians(10.0)
    asis_x, asis_y = 0.2 * np.cos(tilt) - 0.2, -0.2 * np.sin(tilt)
    down, back = -np.array([np.sin(tilt), np.cos(tilt)]), -np.array([np.cos(tilt), -np.sin(tilt)])
    centre = np.array([asis_x, asis_y]) + 0.09 * back + 0.1 * down
    text = (
        "<OpenSimDocument><Model>"
        + marker("R.ASIS", f"{asis_x} {asis_y} 0.12")
        + marker("L.ASIS", f"{asis_x} {asis_y} -0.12")
        + marker("V.Sacral", "-0.2 0 0")
        + hip("r", f"{centre[0]} {centre[1]} 0.085")
        + hip("l", f"{centre[0]} {centre[1]} -0.085")
        + "</Model></OpenSimDocument>"
    )
    path = tmp_path / "pelvis.osim"
    path.write_text(text)
    assert opensim_hip_centre_mm(path) == pytest.approx((90.0, 100.0, 85.0), abs=1e-9)


def test_opensim_knee_translation_from_a_model_file(tmp_path: Path) -> None:
    """The knee's translation splines, scaled by their MultiplierFunction."""
    from biomech_ekf.bench.opensim_gait import opensim_knee_translation

    def knee(side: str) -> str:
        def axis(name: str, ys: str) -> str:
            return (
                f'<TransformAxis name="{name}"><coordinates>knee_angle_{side}</coordinates>'
                "<MultiplierFunction><function><SimmSpline><x> -1 0 1 2</x>"
                f"<y>{ys}</y></SimmSpline></function><scale>2</scale></MultiplierFunction></TransformAxis>"
            )

        return (
            f'<CustomJoint name="knee_{side}"><SpatialTransform>'
            + axis("translation1", " 0.01 0.02 0.03 0.04")
            + axis("translation2", " -0.4 -0.4 -0.4 -0.4")
            + "</SpatialTransform></CustomJoint>"
        )

    path = tmp_path / "knees.osim"
    path.write_text(f"<OpenSimDocument><Model>{knee('r')}{knee('l')}</Model></OpenSimDocument>")
    splines = opensim_knee_translation(path)
    for side in "rl":
        x_of, y_of = splines[side]
        assert float(x_of(0.5)) == pytest.approx(0.05)  # 2 × 0.025: a straight line stays one
        assert float(x_of(0.5, 1)) == pytest.approx(0.02)
        assert float(y_of(1.3, 1)) == pytest.approx(0.0, abs=1e-12)
    path.write_text("<OpenSimDocument><Model></Model></OpenSimDocument>")
    with pytest.raises(ValueError, match="no CustomJoint knee_r"):
        opensim_knee_translation(path)
