"""Functional hip centres (SCoRE) from a movement trial: the truth recovered, and the trials refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from biomech_ekf.bench.mismatch import true_hip_centres
from biomech_ekf.cli.main import main
from biomech_ekf.geometry import fit_rigid
from biomech_ekf.lab_import.functional_joints import functional_hip_centres, score_centre
from biomech_ekf.lab_import.records import LabFileError
from biomech_ekf.lab_import.scaling import marker_tracks, mean_static_markers, read_marker_map
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.model.resources import default_model_file
from biomech_ekf.simulation.bag_export import write_session_bag
from biomech_ekf.simulation.session import SimulationConfig, simulate_session

ROOT = Path(__file__).resolve().parents[1]
PIG_MAP = ROOT / "config" / "marker_maps" / "plug_in_gait_full_body.yaml"


def test_rigid_fits_and_score_on_an_exact_ball_joint() -> None:
    rng = np.random.default_rng(4)
    centre = np.array([0.1, -0.2, 0.9])
    proximal = centre + rng.normal(0.0, 0.08, (4, 3))
    distal = centre + rng.normal(0.0, 0.08, (3, 3)) - [0.0, 0.0, 0.2]
    frames = 60
    rp = Rotation.from_rotvec(rng.normal(0.0, 0.2, (frames, 3))).as_matrix()
    tp = rng.normal(0.0, 0.5, (frames, 3))
    turn = Rotation.from_rotvec(rng.normal(0.0, 0.6, (frames, 3))).as_matrix()
    rd = rp @ turn  # the distal segment turns about the centre relative to the proximal one
    td = tp + np.einsum("fij,j->fi", rp, centre) - np.einsum("fij,j->fi", rd, centre)
    tracks_p = np.einsum("fij,mj->fmi", rp, proximal) + tp[:, None]
    tracks_d = np.einsum("fij,mj->fmi", rd, distal) + td[:, None]
    fitted_r, fitted_t, _ = fit_rigid(proximal, tracks_p)
    np.testing.assert_allclose(fitted_r, rp, atol=1e-12)
    np.testing.assert_allclose(fitted_t, tp, atol=1e-12)
    fit = score_centre(*fit_rigid(proximal, tracks_p)[:2], *fit_rigid(distal, tracks_d)[:2])
    np.testing.assert_allclose(fit.centre_m, centre, atol=1e-10)
    assert fit.residual_rms_mm < 1e-6 and fit.frames == frames
    assert fit.spread_deg[1] > 20.0


@pytest.fixture(scope="module")
def trials(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, dict[str, np.ndarray]]]:
    """A stress-motion and a gait bag of the default model, each with its true static hip centres."""
    tmp = tmp_path_factory.mktemp("functional")
    return {style: _session(style, tmp) for style in ("stress", "gait")}


def _session(style: str, tmp: Path) -> tuple[Path, dict[str, np.ndarray]]:
    """A bag of ``style`` motion after a 1 s stand, and the true static hip centres."""
    model = BodyModel.load(default_model_file())
    config = SimulationConfig(
        duration_s=6.0,
        still_s=1.0,
        marker_noise_m=0.0005,
        dropout_probability=0.0,
        include_cluster_markers=False,
        motion_style=style,
        seed=5,
    )
    session = simulate_session(model, config)
    return write_session_bag(session, model, tmp / style), true_hip_centres(session)


def test_functional_hips_recover_the_simulated_centres(trials, tmp_path: Path) -> None:
    """Every joint moving (the stress motion): both centres within 2 mm; scale writes them."""
    bag, hips = trials["stress"]
    static = mean_static_markers(bag, window=(0.1, 0.9))
    labels, tracks = marker_tracks(bag)
    fits = functional_hip_centres(static, labels, tracks, read_marker_map(PIG_MAP).markers)
    for side in "lr":
        assert np.linalg.norm(fits[side].centre_m - hips[side]) < 0.002, side
        assert fits[side].residual_rms_mm < 10.0
    out = tmp_path / "model"
    argv = ["scale", str(bag), "--markers", str(PIG_MAP), "--mass", "75", "--out", str(out), "--window", "0.1:0.9"]
    assert main([*argv, "--functional-hips", str(bag)]) == 0
    report = yaml.safe_load((out / "scaling.yaml").read_text())
    assert report["hip_regression"].startswith("functional (l: SCoRE over")
    for side in "lr":
        np.testing.assert_allclose(report["joint_centres_static_m"][f"{side}_hip"], fits[side].centre_m, atol=1e-9)


def test_functional_hips_refuse_gait_and_deforming_clusters(
    trials, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    bag, _ = trials["gait"]
    static = mean_static_markers(bag, window=(0.1, 0.9))
    labels, tracks = marker_tracks(bag)
    segments = read_marker_map(PIG_MAP).markers
    with pytest.raises(LabFileError, match="turns the thigh about one axis only"):
        functional_hip_centres(static, labels, tracks, segments)
    out = tmp_path / "model"
    argv = ["scale", str(bag), "--markers", str(PIG_MAP), "--mass", "75", "--out", str(out)]
    assert main([*argv, "--functional-hips", str(bag)]) == 2
    assert "star arc" in capsys.readouterr().err
    # a thigh marker sliding 5 cm on the bone as the hip moves: not two rigid bodies
    stress_bag, _ = trials["stress"]
    labels, tracks = marker_tracks(stress_bag)
    static = mean_static_markers(stress_bag, window=(0.1, 0.9))
    slid = tracks.copy()
    slid[:, labels.index("LTHI"), 2] += 0.05 * np.sin(np.linspace(0.0, 20.0, len(slid)))
    with pytest.raises(LabFileError, match="do not move as two rigid bodies"):
        functional_hip_centres(static, labels, slid, segments)
    with pytest.raises(LabFileError, match="segment r_thigh has 2 markers"):
        functional_hip_centres(
            static,
            [lab for lab in labels if lab != "RTHI"],
            tracks[:, [i for i, lab in enumerate(labels) if lab != "RTHI"]],
            segments,
        )
