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
