"""The real-gait comparison with OpenSim (skipped without the example data)."""

from __future__ import annotations

from pathlib import Path

import pytest

from biomech_ekf.bench.opensim_gait import default_data_dir, run_opensim_gait


def test_skips_without_data(tmp_path: Path) -> None:
    result = run_opensim_gait(tmp_path, data_dir=tmp_path / "nowhere")
    assert "skipped" in result and "not found" in result["skipped"]


@pytest.mark.skipif(not default_data_dir().is_dir(), reason="OpenSim example data not present")
def test_against_opensim(tmp_path: Path) -> None:
    """Knee angles and ankle moments meet the issue's targets; the rest stays near today's figures."""
    result = run_opensim_gait(tmp_path)
    for method in ("ekf", "ik_butterworth"):
        joints = result[method]["joints"]
        for side in "rl":
            assert joints[f"{side}_knee_flexion"]["angle_rms_deg"] < 5.0
            assert joints[f"{side}_knee_flexion"]["angle_r"] > 0.95
            assert joints[f"{side}_ankle_dorsiflexion"]["moment_rms_nm_kg"] < 0.15
            assert joints[f"{side}_ankle_dorsiflexion"]["moment_r"] > 0.95
            assert joints[f"{side}_hip_flexion"]["angle_rms_deg"] < 6.5
            assert joints[f"{side}_hip_flexion"]["moment_rms_nm_kg"] < 0.3
    assert result["ekf"]["root_residual_force_pct_bw"]["rms"] < 20.0
    assert Path(result["plot"]).is_file()
