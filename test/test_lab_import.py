"""Lab file import: TRC, OpenSim .mot ground reactions, C3D (ezc3d), IMU CSV, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.bag.reader import read_measurements
from biomech_ekf.cli.main import main
from biomech_ekf.lab_import import import_files, read_recording
from biomech_ekf.lab_import.records import LabFileError
from biomech_ekf.lab_import.trc import read_trc
from biomech_ekf.measurements import ImuSample, MarkerFrame, WrenchSample

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "opensim_gait10dof"
Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # (x, y, z) -> (x, -z, y)


def _trc_text(rows: list[list[str]], labels: list[str], units: str = "mm", rate: float = 100.0) -> str:
    lines = [
        "PathFileType\t4\t(X/Y/Z)\tsmall.trc",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate:.2f}\t{rate:.2f}\t{len(rows)}\t{len(labels)}\t{units}\t{rate:.2f}\t1\t{len(rows)}",
        "Frame#\tTime\t" + "\t".join(f"{lb}\t\t" for lb in labels),
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(labels))),
        "",
    ]
    lines += ["\t".join(r) for r in rows]
    return "\n".join(lines) + "\n"


def _small_trc(tmp_path: Path, occlude: bool = True) -> tuple[Path, np.ndarray]:
    """3 markers, 5 frames at 100 Hz in mm (Y up); marker B occluded in frame 2; all in frame 3."""
    rng = np.random.default_rng(3)
    xyz_mm = rng.uniform(100.0, 1500.0, size=(5, 3, 3))
    rows = []
    for k in range(5):
        cells = [str(k + 1), f"{k / 100.0:.3f}"]  # rounded times, as TRC files have them
        for i in range(3):
            hidden = occlude and ((k == 2 and i == 1) or k == 3)
            cells += ["", "", ""] if hidden else [f"{v:.6f}" for v in xyz_mm[k, i]]
        rows.append(cells)
    truth = xyz_mm / 1000.0
    if occlude:
        truth[2, 1] = np.nan
        truth[3] = np.nan
    path = tmp_path / "small.trc"
    path.write_text(_trc_text(rows, ["A", "B", "C"]), encoding="utf-8")
    return path, truth


def _bag_measurements(
    bag: Path, plates: dict[str, str] | None = None, imus: list[str] | None = None, markers: bool = True
) -> list:
    topic = "/markers" if markers else None
    stream = read_measurements(bag, topic, imu_topics=imus or [], wrench_topics=plates or {}, require_imus=bool(imus))
    return [m for _, m in stream]


# ---------------------------------------------------------------------- TRC
@pytest.mark.parametrize("up", ["y", "z"])
def test_trc_round_trip(tmp_path: Path, up: str) -> None:
    path, truth = _small_trc(tmp_path)
    bag, _ = import_files([path], tmp_path / "bag", up=up)
    frames = [m for m in _bag_measurements(bag) if isinstance(m, MarkerFrame)]
    assert len(frames) == 5
    rotation = Y_UP if up == "y" else np.eye(3)
    for k, frame in enumerate(frames):
        assert frame.stamp_s == pytest.approx(k / 100.0, abs=1e-9)  # from the rate, not the rounded column
        visible = [i for i in range(3) if np.all(np.isfinite(truth[k, i]))]
        assert frame.labels == tuple("ABC"[i] for i in visible)  # occluded markers are omitted
        if visible:
            np.testing.assert_allclose(frame.positions_m, truth[k, visible] @ rotation.T, atol=1e-6, rtol=0)
    assert frames[3].stamped_at_arrival and frames[3].labels == ()  # nothing visible: empty array at its stamp


def test_trc_units_cm_and_m(tmp_path: Path) -> None:
    rows = [["1", "0.0", "10", "20", "30"], ["2", "0.01", "11", "21", "31"]]
    for units, scale in (("cm", 0.01), ("m", 1.0)):
        p = tmp_path / f"{units}.trc"
        p.write_text(_trc_text(rows, ["A"], units=units), encoding="utf-8")
        np.testing.assert_allclose(read_trc(p).positions_m[1, 0], np.array([11.0, 21.0, 31.0]) * scale)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.replace("\tmm\t", "\tinch\t"), "unknown length unit 'inch'"),
        (lambda t: t.replace("\n1\t0.000\t", "\n1\t0.000\t1\t2\t3\t4\t5\t6\t7\t8\t9\t10\t"), "unequal lengths"),
        (lambda t: t.replace("DataRate", "Rate"), "no DataRate field"),
        (lambda t: t.replace("\n2\t0.010\t", "\n2\tabc\t"), "not a number"),
        (lambda t: t.replace("\t5\t3\tmm", "\t6\t3\tmm"), "NumFrames 6"),
    ],
)
def test_trc_bad_files(tmp_path: Path, edit, message: str) -> None:
    path, _ = _small_trc(tmp_path, occlude=False)
    path.write_text(edit(path.read_text()), encoding="utf-8")
    with pytest.raises(LabFileError, match=message):
        read_trc(path)


def test_trc_marker_never_visible(tmp_path: Path) -> None:
    rows = [["1", "0.0", "10", "20", "30", "", "", ""], ["2", "0.01", "11", "21", "31", "", "", ""]]
    p = tmp_path / "empty.trc"
    p.write_text(_trc_text(rows, ["A", "GONE"]), encoding="utf-8")
    with pytest.raises(LabFileError, match="GONE are never visible"):
        read_trc(p)
    assert read_trc(p, allow_empty_markers=True).labels == ("A",)


def test_wrong_up_axis_is_refused(tmp_path: Path) -> None:
    """A Y-up TRC read as Z-up has markers far below the floor (lateral coordinates)."""
    rows = [["1", "0.0", "500", "1000", "-400"], ["2", "0.01", "510", "1000", "-400"]]
    p = tmp_path / "yup.trc"
    p.write_text(_trc_text(rows, ["A"]), encoding="utf-8")
    with pytest.raises(LabFileError, match="below the floor"):
        read_recording([p], up="z")
    assert read_recording([p], up="y").markers[0].positions_m[0, 0] == pytest.approx([0.5, 0.4, 1.0])


# ---------------------------------------------------------------------- OpenSim .mot
_MOT_COLUMNS = [
    "time",
    "ground_force_vx", "ground_force_vy", "ground_force_vz",
    "ground_force_px", "ground_force_py", "ground_force_pz",
    "1_ground_force_vx", "1_ground_force_vy", "1_ground_force_vz",
    "1_ground_force_px", "1_ground_force_py", "1_ground_force_pz",
    "ground_torque_x", "ground_torque_y", "ground_torque_z",
    "1_ground_torque_x", "1_ground_torque_y", "1_ground_torque_z",
]  # fmt: skip

_LOADS_XML = """<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="30000">
  <ExternalLoads name="loads"><objects>
    <ExternalForce name="right"><isDisabled>false</isDisabled><applied_to_body>calcn_r</applied_to_body>
      <force_expressed_in_body>ground</force_expressed_in_body><point_expressed_in_body>ground</point_expressed_in_body>
      <force_identifier>ground_force_v</force_identifier><point_identifier>ground_force_p</point_identifier>
      <torque_identifier>ground_torque_</torque_identifier></ExternalForce>
    <ExternalForce name="left"><isDisabled>false</isDisabled><applied_to_body>calcn_l</applied_to_body>
      <force_identifier>1_ground_force_v</force_identifier><point_identifier>1_ground_force_p</point_identifier>
      <torque_identifier>1_ground_torque_</torque_identifier></ExternalForce>
  </objects></ExternalLoads>
</OpenSimDocument>
"""


def _mot(tmp_path: Path, rows: list[list[float]], columns: list[str] = _MOT_COLUMNS, xml: bool = True) -> Path:
    path = tmp_path / "trial_grf.mot"
    text = [
        "trial_grf.mot",
        "version=1",
        f"nRows={len(rows)}",
        f"nColumns={len(columns)}",
        "inDegrees=yes",
        "endheader",
    ]
    text.append("\t".join(columns))
    text += ["\t".join(f"{v:.10g}" for v in r) for r in rows]
    path.write_text("\n".join(text) + "\n", encoding="utf-8")
    if xml:
        path.with_suffix(".xml").write_text(_LOADS_XML, encoding="utf-8")
    return path


def _mot_rows() -> list[list[float]]:
    rows = []
    for k in range(4):
        t = k / 600.0
        right = [30.0 + k, 700.0, -20.0, 0.4 + 0.01 * k, 0.0, 0.12, 0.0, 9.0 + k, 0.0]  # F, p, T (OpenSim: Y up)
        left = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # swing: no load, CoP 0
        rows.append([t, *right[:6], *left[:6], *right[6:], *left[6:]])
    return rows


def test_mot_wrench_about_lab_origin(tmp_path: Path) -> None:
    """M_O = p × F + T, by hand for row 2, then rotated Y-up → Z-up; the ExternalLoads names plates."""
    path = _mot(tmp_path, _mot_rows())
    bag, recording = import_files([path], tmp_path / "bag")  # .mot: Y up by default
    assert [p.name for p in recording.plates] == ["right", "left"]
    samples = _bag_measurements(bag, {"/force_plate/right": "right", "/force_plate/left": "left"}, markers=False)
    right = [s for s in samples if isinstance(s, WrenchSample) and s.plate == "right"]
    left = [s for s in samples if isinstance(s, WrenchSample) and s.plate == "left"]
    assert len(right) == len(left) == 4
    fx, fy, fz, px, py, pz, ty = 32.0, 700.0, -20.0, 0.42, 0.0, 0.12, 11.0
    moment_yup = np.array([py * fz - pz * fy, pz * fx - px * fz, px * fy - py * fx + 0.0]) + np.array([0.0, ty, 0.0])
    # hand: Mx = 0·(−20) − 0.12·700 = −84; My = 0.12·32 − 0.42·(−20) + 11 = 23.24; Mz = 0.42·700 = 294
    np.testing.assert_allclose(moment_yup, [-84.0, 23.24, 294.0], atol=1e-12)
    # Z-up: (x, y, z) -> (x, -z, y)
    np.testing.assert_allclose(right[2].force_n, [fx, -fz, fy], atol=1e-9)
    np.testing.assert_allclose(right[2].torque_nm, [-84.0, -294.0, 23.24], atol=1e-9)
    assert right[2].stamp_s == pytest.approx(2 / 600.0, abs=1e-9)
    np.testing.assert_allclose(left[1].force_n, 0.0)
    np.testing.assert_allclose(left[1].torque_nm, 0.0)
    params = (bag / "force_plates.yaml").read_text()
    assert "segment: r_foot" in params and "segment: l_foot" in params


def test_mot_without_xml_names_plates_in_order(tmp_path: Path) -> None:
    path = _mot(tmp_path, _mot_rows(), xml=False)
    assert [p.name for p in read_recording([path]).plates] == ["plate1", "plate2"]


def test_mot_bad_files(tmp_path: Path) -> None:
    columns = [c for c in _MOT_COLUMNS if c != "1_ground_force_pz"]
    rows = [[v for c, v in zip(_MOT_COLUMNS, r, strict=True) if c != "1_ground_force_pz"] for r in _mot_rows()]
    with pytest.raises(LabFileError, match="missing centre-of-pressure channel 1_ground_force_pz"):
        read_recording([_mot(tmp_path, rows, columns)])
    rows = _mot_rows()
    rows[1] = rows[1][:-1]
    with pytest.raises(LabFileError, match="unequal lengths"):
        read_recording([_mot(tmp_path, rows)])
    rows = _mot_rows()
    for r in rows:
        r[4:7] = [400.0, 0.0, 120.0]  # CoP in mm
    with pytest.raises(LabFileError, match="millimetres"):
        read_recording([_mot(tmp_path, rows)])
    with pytest.raises(LabFileError, match="largest force is along"):
        read_recording([_mot(tmp_path, _mot_rows())], up="z")  # vertical is Y in the file


# ---------------------------------------------------------------------- C3D
def _plate_frame(corners_lab: np.ndarray) -> np.ndarray:
    x = corners_lab[:, 0] - corners_lab[:, 1]
    y = corners_lab[:, 0] - corners_lab[:, 3]
    z = np.cross(x, y)
    y = np.cross(z, x)
    return np.column_stack([v / np.linalg.norm(v) for v in (x, y, z)])


def test_c3d_round_trip(tmp_path: Path) -> None:
    """Markers (residual −1 = occluded) and two plates (types 2 and 4, z-down plate axes, origin
    below the surface) written by ezc3d; the imported wrench (reaction, lab origin) to 1e-6."""
    ezc3d = pytest.importorskip("ezc3d")
    rng = np.random.default_rng(7)
    n_frames, per_frame = 6, 10
    rate, analog_rate = 100.0, 1000.0
    labels = ["LASI", "RASI", "LHEE"]
    markers_mm = rng.uniform(100.0, 1000.0, size=(3, len(labels), n_frames))
    residuals = np.zeros((1, len(labels), n_frames))
    residuals[0, 1, 2] = -1.0  # RASI invalid in frame 3
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = labels
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    points = np.ones((4, len(labels), n_frames))
    points[:3] = markers_mm
    c3d["data"]["points"] = points
    c3d["data"]["meta_points"]["residuals"] = residuals
    # plates: corners (mm, lab, Z up) numbered so the plate's z points down; origin 40 mm below
    centres = [np.array([300.0, 200.0, 0.0]), np.array([900.0, 200.0, 0.0])]
    half = np.array([[200.0, -200.0, -200.0, 200.0], [-300.0, -300.0, 300.0, 300.0], [0.0] * 4])
    corners = np.stack([c[:, None] + half for c in centres], axis=2)  # (3, 4, 2)
    origin_mm = np.array([[2.0, -1.0], [3.0, 1.5], [-40.0, 38.0]])  # plate 2 given with +z (taken as −z)
    cal = (np.eye(6) + 0.05 * rng.standard_normal((6, 6))).astype(np.float32).astype(float)  # stored as float32
    samples = n_frames * per_frame
    truth_f, truth_m = [], []
    channels = np.zeros((12, samples))
    for p in range(2):
        axes = _plate_frame(corners[:, :, p] / 1000.0)
        centre = corners[:, :, p].mean(axis=1) / 1000.0
        origin = origin_mm[:, p] / 1000.0 * (1 if origin_mm[2, p] < 0 else -1)
        f_lab = np.column_stack(
            [rng.normal(20, 5, samples), rng.normal(-10, 5, samples), rng.uniform(300, 800, samples)]
        )
        cop = centre + np.column_stack([rng.uniform(-0.1, 0.1, (samples, 2)), np.zeros(samples)])
        m_lab = np.cross(cop, f_lab) + np.column_stack([np.zeros((samples, 2)), rng.normal(0, 2, samples)])
        load_f = -f_lab @ axes  # load on the plate, plate axes
        load_m_centre = (-(m_lab - np.cross(centre, f_lab))) @ axes  # about the surface centre
        six = np.column_stack([load_f, (load_m_centre - np.cross(load_f, origin)) * 1000.0])  # M_o, N·mm
        raw = six @ np.linalg.inv(cal).T if p == 1 else six  # type 4: channels before the calibration matrix
        raw = raw.astype(np.float32).astype(float)  # what a C3D file stores
        six = raw @ cal.T if p == 1 else raw
        # the truth of the stored channels, by the inverse of the lines above
        f_lab = -(six[:, :3] @ axes.T)
        m_lab = -((six[:, 3:] / 1000.0 + np.cross(six[:, :3], origin)) @ axes.T) + np.cross(centre, f_lab)
        truth_f.append(f_lab)
        truth_m.append(m_lab)
        channels[6 * p : 6 * p + 6] = raw.T
    c3d["parameters"]["ANALOG"]["RATE"]["value"] = [analog_rate]
    c3d["parameters"]["ANALOG"]["LABELS"]["value"] = [
        f"{q}{p + 1}" for p in range(2) for q in ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
    ]
    c3d["parameters"]["ANALOG"]["UNITS"]["value"] = ["N", "N", "N", "Nmm", "Nmm", "Nmm"] * 2
    c3d["data"]["analogs"] = channels[None]
    fp = c3d["parameters"]["FORCE_PLATFORM"]
    fp["USED"]["value"] = [2]
    fp["TYPE"]["value"] = [2, 4]
    fp["CHANNEL"]["value"] = np.arange(1, 13).reshape(2, 6).T
    fp["CORNERS"]["value"] = corners
    fp["ORIGIN"]["value"] = origin_mm
    cal_param = np.zeros((6, 6, 2))
    cal_param[:, :, 0] = np.eye(6)
    cal_param[:, :, 1] = cal
    fp["CAL_MATRIX"]["value"] = cal_param
    path = tmp_path / "trial.c3d"
    c3d.write(str(path))

    bag, recording = import_files([path], tmp_path / "bag")  # .c3d: Z up by default
    assert not any("rotated" in n for n in recording.notes)
    measurements = _bag_measurements(bag, {"/force_plate/plate1": "plate1", "/force_plate/plate2": "plate2"})
    frames = [m for m in measurements if isinstance(m, MarkerFrame)]
    assert len(frames) == n_frames
    for k, frame in enumerate(frames):
        visible = [i for i in range(3) if residuals[0, i, k] >= 0]
        assert frame.labels == tuple(labels[i] for i in visible)
        np.testing.assert_allclose(frame.positions_m, markers_mm[:, visible, k].T / 1000.0, atol=1e-6, rtol=0)
    for p in range(2):
        wrenches = [m for m in measurements if isinstance(m, WrenchSample) and m.plate == f"plate{p + 1}"]
        assert len(wrenches) == samples
        assert wrenches[15].stamp_s == pytest.approx(15 / analog_rate, abs=1e-9)
        np.testing.assert_allclose([w.force_n for w in wrenches], truth_f[p], atol=1e-6, rtol=0)
        np.testing.assert_allclose([w.torque_nm for w in wrenches], truth_m[p], atol=1e-6, rtol=0)
    # and against ezc3d's own force-platform module: the load on the plate (lab axes), moment about
    # the surface centre in N·mm
    for p, platform in enumerate(ezc3d.c3d(str(path), extract_forceplat_data=True)["data"]["platform"]):
        centre = corners[:, :, p].mean(axis=1) / 1000.0
        f_ez = -platform["force"].T
        m_ez = -platform["moment"].T / 1000.0 + np.cross(centre, f_ez)
        np.testing.assert_allclose(f_ez, truth_f[p], atol=1e-6, rtol=0)
        np.testing.assert_allclose(m_ez, truth_m[p], atol=1e-6, rtol=0)


def test_c3d_without_ezc3d_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import builtins

    real_import = builtins.__import__

    def no_ezc3d(name, *args, **kwargs):
        if name == "ezc3d":
            raise ImportError("no ezc3d")
        return real_import(name, *args, **kwargs)

    path = tmp_path / "x.c3d"
    path.write_bytes(b"\x02\x50" + bytes(510))
    monkeypatch.setattr(builtins, "__import__", no_ezc3d)
    with pytest.raises(LabFileError, match=r"pip install 'biomech_ekf\[lab\]'"):
        read_recording([path])


# ---------------------------------------------------------------------- IMU CSV
def test_imu_csv(tmp_path: Path) -> None:
    csv_path = tmp_path / "imus.csv"
    csv_path.write_text(
        "t_ms,gx,gy,gz,ax,ay,az\n0,0,0,90,0,0,1\n5,10,0,0,0,0.5,1\n10,,0,0,0,0,1\n15,0,0,0,1,0,0\n", encoding="utf-8"
    )
    imu_map = tmp_path / "map.yaml"
    imu_map.write_text(
        "time: {column: t_ms, unit: ms}\ngyro_unit: deg/s\naccel_unit: g\n"
        "imus:\n  pelvis_imu:\n    gyro: [gx, gy, gz]\n    accel: [ax, ay, az]\n",
        encoding="utf-8",
    )
    bag, _ = import_files([csv_path], tmp_path / "bag", imu_map=imu_map)
    samples = [m for m in _bag_measurements(bag, imus=["/imu/pelvis_imu"], markers=False) if isinstance(m, ImuSample)]
    assert [s.stamp_s for s in samples] == pytest.approx([0.0, 0.005, 0.015])  # the incomplete row is dropped
    np.testing.assert_allclose(samples[0].angular_velocity_rad_s, [0, 0, np.pi / 2])
    np.testing.assert_allclose(samples[1].linear_acceleration_m_s2, [0, 0.5 * 9.80665, 9.80665])
    assert samples[0].frame_id == "pelvis_imu"
    imu_map.write_text("rate_hz: 200\nimus:\n  a: {gyro: [gx, gy, gq], accel: [ax, ay, az]}\n", encoding="utf-8")
    with pytest.raises(LabFileError, match="missing IMU 'a' gyro column 'gq'"):
        read_recording([csv_path], imu_map=imu_map)


# ---------------------------------------------------------------------- CLI
def test_cli_import_and_bad_file_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = _small_trc(tmp_path)
    assert main(["import", str(path), "--out", str(tmp_path / "bag")]) == 0
    out = capsys.readouterr().out
    assert "Y-up lab frame rotated to the Z-up mocap frame" in out
    bad = tmp_path / "bad.trc"
    bad.write_text(path.read_text().replace("\tmm\t", "\tfeet\t"), encoding="utf-8")
    assert main(["import", str(bad), "--out", str(tmp_path / "bag2")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown length unit 'feet'" in err and "Traceback" not in err
    assert main(["import", str(tmp_path / "x.xyz"), "--out", str(tmp_path / "bag3")]) == 2


@pytest.mark.skipif(not DATA.is_dir(), reason="OpenSim example data not present (../shared/data/opensim_gait10dof)")
def test_opensim_walk_imports(tmp_path: Path) -> None:
    """The real trial: 151 frames of 41 markers, two plates on the feet carrying the body weight."""
    _bag, recording = import_files([DATA / "subject01_walk.trc", DATA / "subject01_walk_grf.mot"], tmp_path / "walk")
    markers = recording.markers[0]
    assert markers.positions_m.shape == (151, 41, 3)
    assert 0.9 < np.nanmedian(markers.positions_m[:, markers.labels.index("R.ASIS"), 2]) < 1.2  # Z up, metres
    assert {p.name: p.applied_to_body for p in recording.plates} == {"right": "calcn_r", "left": "calcn_l"}
    total = recording.plates[0].force_n[:, 2] + recording.plates[1].force_n[:, 2]
    assert 650.0 < total.mean() < 780.0  # ≈ 72.6 kg × g on average over two gait cycles
    # the right plate loads while the right heel is low
    heel = markers.positions_m[:, markers.labels.index("R.Heel"), 2]
    loaded = np.interp(markers.times_s, recording.plates[0].times_s, recording.plates[0].force_n[:, 2]) > 100.0
    assert np.nanmean(heel[loaded]) < np.nanmean(heel[~loaded])
