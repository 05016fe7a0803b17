"""C3D force plates of types 1 and 3 and the FORCE_PLATFORM:ZERO baseline, against physics.

Each file is written with ezc3d from a physically defined load; the truth (the reaction on the
foot, lab axes, about the lab origin) is computed from that load directly, never through the
importer's formulas. Values are chosen exactly representable in the float32 a C3D file stores
(forces in 1/64 N, corners in whole mm: yaw angles from 3-4-5 triangles), so 1e-6 is a fair
tolerance.

References used for the conventions (c3d.org = the C3D standard, github c3d-community/c3d.org):

* FORCE_PLATFORM:CORNERS: corner *i* lies in quadrant *i* of the plate's x-y plane,
  ``(+x +y), (−x +y), (−x −y), (+x −y)``; real plates have z pointing down (into the plate).
* FORCE_PLATFORM:ORIGIN, TYPE-3: ``(a, b, az0)``; ``a`` the distance of the sensor axes from the
  plate's y-axis, ``b`` from its x-axis, ``az0`` the offset between the sensor plane and the
  working surface, "normally negative" since z points down.
* Kistler "Force plate formulae" (as implemented in MOtoNMS ``computeMomentsFP3.m`` and the
  BMClab ``KistlerForcePlateCalculation`` notebook): ``Mx = b (fz1 + fz2 − fz3 − fz4)``,
  ``My = a (−fz1 + fz2 + fz3 − fz4)``, ``Mz = b (−fx12 + fx34) + a (fy14 − fy23)``,
  ``Mx' = Mx + Fy·az0``, ``My' = My − Fx·az0``. Read as ``M = Σ rᵢ × fᵢ`` these put sensor 1 at
  ``(+a, +b)``, 2 at ``(−a, +b)``, 3 at ``(−a, −b)``, 4 at ``(+a, −b)`` and the sensor plane at
  ``z = −az0`` (below the surface) — the layout the tests below build the load from.
* FORCE_PLATFORM:ZERO: a range of 1-based 3D frames whose per-channel mean is subtracted;
  ``0 0`` means no correction, and ``0 N`` is read as ``1 N``.
* TYPE-1: channels ``Fx Fy Fz Px Py Mz`` (centre of pressure on the surface, free moment).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.bag.reader import read_measurements
from biomech_ekf.cli.main import main
from biomech_ekf.lab_import import import_files
from biomech_ekf.lab_import.c3d import read_c3d
from biomech_ekf.lab_import.records import LabFileError
from biomech_ekf.measurements import WrenchSample

ezc3d = pytest.importorskip("ezc3d")

RATE, ANALOG_RATE = 100.0, 1000.0
PER_FRAME = int(ANALOG_RATE / RATE)


def _plate_rotation(cos: float, sin: float) -> np.ndarray:
    """Plate axes (columns) in the lab: a yaw about the lab's Z, then z turned down (a half turn
    about the plate's x): x_p = (c, s, 0), y_p = (s, −c, 0), z_p = (0, 0, −1)."""
    yaw = np.array([[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]])
    return yaw @ np.diag([1.0, -1.0, -1.0])


def _corners_mm(centre_mm: np.ndarray, rot: np.ndarray, half_x: float, half_y: float) -> np.ndarray:
    """(3, 4): corner i in quadrant i of the plate's x-y plane, in the lab."""
    quadrants = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
    local = np.column_stack([quadrants * [half_x, half_y], np.zeros(4)])
    corners = centre_mm[:, None] + rot @ local.T
    np.testing.assert_array_equal(corners, np.round(corners))  # whole mm: exact in float32
    return corners


def _quantised(values: np.ndarray, step: float = 1.0 / 64.0) -> np.ndarray:
    return np.round(np.asarray(values) / step) * step


def _write_c3d(
    path: Path,
    *,
    types: list[int],
    channel: np.ndarray,
    corners_mm: np.ndarray,
    origin_mm: np.ndarray,
    analogs: np.ndarray,
    units: list[str],
    zero: list[int] | None = None,
) -> Path:
    """A C3D (POINT unit mm) with one marker at 0.9 m and the given plates and analog channels."""
    n_frames = analogs.shape[1] // PER_FRAME
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [RATE]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ["M1"]
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    points = np.ones((4, 1, n_frames))
    points[:3, 0] = np.array([[100.0], [200.0], [900.0]])
    c3d["data"]["points"] = points
    c3d["parameters"]["ANALOG"]["RATE"]["value"] = [ANALOG_RATE]
    c3d["parameters"]["ANALOG"]["LABELS"]["value"] = [f"A{i + 1}" for i in range(analogs.shape[0])]
    c3d["parameters"]["ANALOG"]["UNITS"]["value"] = units
    c3d["data"]["analogs"] = analogs[None]
    fp = c3d["parameters"]["FORCE_PLATFORM"]
    fp["USED"]["value"] = [len(types)]
    fp["TYPE"]["value"] = types
    fp["CHANNEL"]["value"] = channel
    fp["CORNERS"]["value"] = corners_mm
    fp["ORIGIN"]["value"] = origin_mm
    if zero is not None:
        fp["ZERO"]["value"] = zero
    c3d.write(str(path))
    return path


# ---------------------------------------------------------------------- Kistler (type 3)
def _sensor_positions_m(a_mm: float, b_mm: float, az0_mm: float) -> np.ndarray:
    """(4, 3) sensor positions about the surface centre, plate axes: sensor plane at z = −az0 (> 0: below)."""
    xy = np.array([[a_mm, b_mm], [-a_mm, b_mm], [-a_mm, -b_mm], [a_mm, -b_mm]])
    return np.column_stack([xy, np.full(4, -az0_mm)]) / 1000.0


def _kistler_channels(sensor_f: np.ndarray) -> np.ndarray:
    """(8, T) ``fx12 fx34 fy14 fy23 fz1 fz2 fz3 fz4`` from the sensor forces (T, 4, 3), plate axes."""
    f = sensor_f
    return np.stack(
        [
            f[:, 0, 0] + f[:, 1, 0],
            f[:, 2, 0] + f[:, 3, 0],
            f[:, 0, 1] + f[:, 3, 1],
            f[:, 1, 1] + f[:, 2, 1],
            f[:, 0, 2],
            f[:, 1, 2],
            f[:, 2, 2],
            f[:, 3, 2],
        ]
    )


def _reaction_from_sensors(
    sensor_f: np.ndarray, sensors_m: np.ndarray, rot: np.ndarray, centre_m: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The reaction on the foot, lab axes, about the lab origin: minus Σ fᵢ and minus Σ rᵢ × fᵢ,
    each sensor force taken at its own point in the lab (the plate is in static equilibrium, so
    the load on it is what its sensors carry)."""
    where = centre_m + sensors_m @ rot.T  # (4, 3) lab
    f_lab = sensor_f @ rot.T  # (T, 4, 3) lab
    return -f_lab.sum(axis=1), -np.cross(where[None], f_lab).sum(axis=1)


def _random_sensor_forces(rng: np.random.Generator, samples: int) -> np.ndarray:
    """(T, 4, 3): a standing load, down into the plate (+z plate) with shear, per sensor."""
    f = np.concatenate([rng.normal(0.0, 15.0, (samples, 4, 2)), rng.uniform(20.0, 400.0, (samples, 4, 1))], axis=2)
    return _quantised(f)


_KISTLER = [  # (a, b, az0) mm, half sizes mm, centre mm, yaw (cos, sin); plate 2 gives az0 with the wrong sign
    ((120.0, 200.0, -53.0), (200.0, 300.0), np.array([400.0, 350.0, 0.0]), (0.8, 0.6)),
    ((210.0, 350.0, 65.0), (300.0, 450.0), np.array([1400.0, -250.0, 12.0]), (-0.6, 0.8)),
]


def test_kistler_type3_against_the_sensor_forces(tmp_path: Path) -> None:
    """Two Kistler plates (8 channels each; plate 2's channels stored in a shuffled order named by
    FORCE_PLATFORM:CHANNEL), yawed in the lab with z down; random forces on the four sensors. The
    imported WrenchStamped samples equal the reaction computed from the sensor forces at their
    points (Σ rᵢ × fᵢ), to 1e-6; ezc3d's force-platform module agrees for plate 1."""
    rng = np.random.default_rng(11)
    samples = 3 * PER_FRAME
    analogs = np.zeros((16, samples))
    channel = np.zeros((8, 2), dtype=int)
    shuffle = rng.permutation(8)  # plate 2: its quantity j is stored in analog channel 9 + shuffle[j]
    corners = np.zeros((3, 4, 2))
    origin = np.zeros((3, 2))
    truth = []
    for p, ((a, b, az0), (hx, hy), centre_mm, yaw) in enumerate(_KISTLER):
        rot = _plate_rotation(*yaw)
        corners[:, :, p] = _corners_mm(centre_mm, rot, hx, hy)
        origin[:, p] = (a, b, az0)
        sensor_f = _random_sensor_forces(rng, samples)
        sensors_m = _sensor_positions_m(a, b, -abs(az0))  # the sensor plane is below the surface either way
        truth.append(_reaction_from_sensors(sensor_f, sensors_m, rot, centre_mm / 1000.0))
        eight = _kistler_channels(sensor_f)
        slots = np.arange(8) if p == 0 else 8 + shuffle
        analogs[slots] = eight
        channel[:, p] = slots + 1
    assert np.array_equal(analogs, analogs.astype(np.float32))  # stored exactly
    path = _write_c3d(
        tmp_path / "kistler.c3d",
        types=[3, 3],
        channel=channel,
        corners_mm=corners,
        origin_mm=origin,
        analogs=analogs,
        units=["N"] * 16,
    )

    bag, _ = import_files([path], tmp_path / "bag")
    topics = {f"/force_plate/plate{p + 1}": f"plate{p + 1}" for p in range(2)}
    stream = [m for _, m in read_measurements(bag, None, imu_topics=[], wrench_topics=topics, require_imus=False)]
    for p in range(2):
        wrenches = [m for m in stream if isinstance(m, WrenchSample) and m.plate == f"plate{p + 1}"]
        assert len(wrenches) == samples
        np.testing.assert_allclose([w.force_n for w in wrenches], truth[p][0], atol=1e-6, rtol=0)
        np.testing.assert_allclose([w.torque_nm for w in wrenches], truth[p][1], atol=1e-6, rtol=0)
        assert np.all(np.array([w.force_n for w in wrenches])[:, 2] > 0)  # the reaction pushes up

    # ezc3d: the load on the plate in lab axes, its moment about the surface centre in N·mm. Plate 1
    # only: for an ORIGIN z > 0 ezc3d negates the whole ORIGIN, a and b included, which flips Mx, My, Mz.
    platform = ezc3d.c3d(str(path), extract_forceplat_data=True)["data"]["platform"][0]
    centre = corners[:, :, 0].mean(axis=1) / 1000.0
    f_ez = -platform["force"].T
    m_ez = -platform["moment"].T / 1000.0 + np.cross(centre, f_ez)
    np.testing.assert_allclose(f_ez, truth[0][0], atol=1e-6, rtol=0)
    np.testing.assert_allclose(m_ez, truth[0][1], atol=1e-6, rtol=0)


def test_kistler_single_sensor_by_hand(tmp_path: Path) -> None:
    """One vertical 100 N on sensor 1 only, plate axes = lab x, −y, −z, surface centre at the lab
    origin: the sensor sits at (+a, +b) plate = (0.12, −0.2, −0.053) m lab, the reaction is
    (0, 0, 100) N there, so M_O = r × F = (−0.2·100, −0.12·100, 0) = (−20, −12, 0) N·m."""
    samples = PER_FRAME
    sensor_f = np.zeros((samples, 4, 3))
    sensor_f[:, 0, 2] = 100.0
    rot = _plate_rotation(1.0, 0.0)
    path = _write_c3d(
        tmp_path / "one.c3d",
        types=[3],
        channel=np.arange(1, 9).reshape(8, 1),
        corners_mm=_corners_mm(np.zeros(3), rot, 200.0, 300.0)[:, :, None],
        origin_mm=np.array([[120.0], [200.0], [-53.0]]),
        analogs=_kistler_channels(sensor_f),
        units=["N"] * 8,
    )
    _, plates = read_c3d(path)
    np.testing.assert_allclose(plates[0].force_n, np.tile([0.0, 0.0, 100.0], (samples, 1)), atol=1e-9)
    np.testing.assert_allclose(plates[0].moment_nm, np.tile([-20.0, -12.0, 0.0], (samples, 1)), atol=1e-9)
    # and a shear on sensor 1: +10 N along the plate's x (= lab x), 0.053 m below the surface
    sensor_f[:, 0, 0] = 10.0
    path = _write_c3d(
        tmp_path / "two.c3d",
        types=[3],
        channel=np.arange(1, 9).reshape(8, 1),
        corners_mm=_corners_mm(np.zeros(3), rot, 200.0, 300.0)[:, :, None],
        origin_mm=np.array([[120.0], [200.0], [-53.0]]),
        analogs=_kistler_channels(sensor_f),
        units=["N"] * 8,
    )
    _, plates = read_c3d(path)
    r = np.array([0.12, -0.2, -0.053])
    # (0.12, −0.2, −0.053) × (−10, 0, 100) = (−0.2·100 − 0, −0.053·(−10) − 0.12·100, 0 − (−0.2)(−10))
    np.testing.assert_allclose(np.cross(r, [-10.0, 0.0, 100.0]), [-20.0, -11.47, -2.0], atol=1e-12)
    np.testing.assert_allclose(plates[0].force_n[0], [-10.0, 0.0, 100.0], atol=1e-9)
    np.testing.assert_allclose(plates[0].moment_nm[0], [-20.0, -11.47, -2.0], atol=1e-9)


# ---------------------------------------------------------------------- type 1 (CoP + free moment)
def test_type1_force_at_cop_with_free_moment(tmp_path: Path) -> None:
    """Type 1 (Fx Fy Fz Px Py Mz): a load on the plate F at the CoP p (on the surface, plate
    axes, mm) and a free moment Tz about the plate's z. The reaction on the foot in the lab: −R F,
    at the lab point c + R p, and the free moment −Tz·z_p; M_O = (c + R p) × (−R F) − Tz·z_p.
    Plate 1: Tz in N·mm; plate 2: Tz in N·m. Sample 0 of plate 1 is also checked by hand."""
    rng = np.random.default_rng(5)
    samples = 2 * PER_FRAME
    specs = [  # centre mm, yaw, Tz unit and its N·m per unit
        (np.array([500.0, 300.0, 0.0]), (1.0, 0.0), "Nmm", 1e-3),
        (np.array([-700.0, 900.0, 5.0]), (0.6, -0.8), "N.m", 1.0),
    ]
    analogs = np.zeros((12, samples))
    corners = np.zeros((3, 4, 2))
    truth = []
    for p, (centre_mm, yaw, _unit, per_unit) in enumerate(specs):
        rot = _plate_rotation(*yaw)
        corners[:, :, p] = _corners_mm(centre_mm, rot, 200.0, 300.0)
        load = _quantised(np.column_stack([rng.normal(0, 40, (samples, 2)), rng.uniform(100, 800, samples)]))
        cop_mm = _quantised(np.column_stack([rng.uniform(-150, 150, samples), rng.uniform(-250, 250, samples)]))
        tz = _quantised(rng.normal(0.0, 3.0, samples) / per_unit, 1.0 / 1024.0)  # in the channel's unit
        if p == 0:  # the hand-checked sample
            load[0], cop_mm[0], tz[0] = (10.0, 20.0, 600.0), (50.0, -100.0), 2000.0
        analogs[6 * p : 6 * p + 6] = np.column_stack([load, cop_mm, tz]).T
        cop_lab = centre_mm / 1000.0 + np.column_stack([cop_mm / 1000.0, np.zeros(samples)]) @ rot.T
        force = -(load @ rot.T)
        moment = np.cross(cop_lab, force) - np.outer(tz * per_unit, rot[:, 2])
        truth.append((force, moment, cop_lab))
    assert np.array_equal(analogs, analogs.astype(np.float32))
    # by hand, plate 1 sample 0: axes x, −y, −z; F_load (10, 20, 600) → reaction (−10, 20, 600) N;
    # CoP (0.5 + 0.05, 0.3 + 0.1, 0) m; p × F = (0.4·600, −0.55·600, 0.55·20 + 0.4·10) = (240, −330, 15);
    # free moment 2 N·m about z_p = −Z on the plate → +2 about Z on the foot: (240, −330, 17)
    np.testing.assert_allclose(truth[0][0][0], [-10.0, 20.0, 600.0], atol=1e-12)
    np.testing.assert_allclose(truth[0][1][0], [240.0, -330.0, 17.0], atol=1e-12)
    path = _write_c3d(
        tmp_path / "type1.c3d",
        types=[1, 1],
        channel=np.arange(1, 13).reshape(2, 6).T,
        corners_mm=corners,
        origin_mm=np.array([[0.0, 0.0], [0.0, 0.0], [-40.0, -40.0]]),
        analogs=analogs,
        units=["N", "N", "N", "mm", "mm", "Nmm", "N", "N", "N", "mm", "mm", "N.m"],
    )
    _, plates = read_c3d(path)
    for p in range(2):
        np.testing.assert_allclose(plates[p].force_n, truth[p][0], atol=1e-6, rtol=0)
        np.testing.assert_allclose(plates[p].moment_nm, truth[p][1], atol=1e-6, rtol=0)
    # ezc3d: the load on the plate and the CoP in the lab (mm). (Its type-1 "moment" is
    # F × CoP − Tz, the opposite sign of its types 2-4, so it is not compared.)
    for p, platform in enumerate(ezc3d.c3d(str(path), extract_forceplat_data=True)["data"]["platform"]):
        np.testing.assert_allclose(-platform["force"].T, truth[p][0], atol=1e-6, rtol=0)
        np.testing.assert_allclose(platform["center_of_pressure"].T / 1000.0, truth[p][2], atol=1e-6, rtol=0)


# ---------------------------------------------------------------------- FORCE_PLATFORM:ZERO
@pytest.mark.parametrize(
    ("zero", "unloaded", "subtracted"),
    [
        ([3, 4], (3, 4), True),  # frames 3-4 = samples 20..39, loaded frames on both sides
        ([1, 4], (1, 4), True),
        ([0, 4], (1, 4), True),  # the standard: "0,10 should be interpreted as 1 to 10"
        ([0, 0], (3, 4), False),  # no correction
        ([4, 3], (3, 4), False),  # first > last: not a range
        ([1, 0], (3, 4), False),  # ezc3d's default
        ([20, 30], (3, 4), False),  # past the end of the recording: nothing to average
    ],
)
def test_zero_baseline(tmp_path: Path, zero: list[int], unloaded: tuple[int, int], subtracted: bool) -> None:
    """A Kistler plate over 8 frames, unloaded in the frames ``unloaded`` (1-based) and loaded in
    the others; every channel carries a constant offset, and the unloaded frames a noise of zero
    mean over exactly those frames (an offset or a noise on a channel is one on a sensor's force,
    so the truth is still Σ rᵢ × fᵢ). A valid ZERO range removes exactly the offsets: the
    unloaded frames then read the noise alone, mean zero; a range one sample off either way
    would average loaded samples or a part of the noise. An invalid range leaves the channels as
    recorded."""
    rng = np.random.default_rng(17)
    samples = 8 * PER_FRAME
    sensor_f = _random_sensor_forces(rng, samples)
    quiet = slice((unloaded[0] - 1) * PER_FRAME, unloaded[1] * PER_FRAME)
    noise = _quantised(rng.normal(0.0, 2.0, sensor_f[quiet].shape))
    noise[-1] = -noise[:-1].sum(axis=0)  # mean exactly zero over the unloaded samples (1/64 N steps)
    sensor_f[quiet] = noise
    offset = _quantised(rng.uniform(-30.0, 30.0, (1, 4, 3)))
    (a, b, az0), (hx, hy), centre_mm, yaw = _KISTLER[0]
    rot = _plate_rotation(*yaw)
    path = _write_c3d(
        tmp_path / "zero.c3d",
        types=[3],
        channel=np.arange(1, 9).reshape(8, 1),
        corners_mm=_corners_mm(centre_mm, rot, hx, hy)[:, :, None],
        origin_mm=np.array([[a], [b], [az0]]),
        analogs=_kistler_channels(sensor_f + offset),
        units=["N"] * 8,
        zero=zero,
    )
    sensors_m = _sensor_positions_m(a, b, az0)
    carried = sensor_f if subtracted else sensor_f + offset
    force, moment = _reaction_from_sensors(carried, sensors_m, rot, centre_mm / 1000.0)
    _, plates = read_c3d(path)
    np.testing.assert_allclose(plates[0].force_n, force, atol=1e-6, rtol=0)
    np.testing.assert_allclose(plates[0].moment_nm, moment, atol=1e-6, rtol=0)
    quiet_mean = np.abs(plates[0].force_n[quiet].mean(axis=0)).max()
    assert (quiet_mean < 1e-9) if subtracted else (quiet_mean > 1.0)


# ---------------------------------------------------------------------- bad plate descriptions
def _type2_file(tmp_path: Path, **edits) -> Path:
    """One type-2 plate, 6 channels; ``edits`` replace the FORCE_PLATFORM parameters."""
    rot = _plate_rotation(1.0, 0.0)
    params = {
        "types": [2],
        "channel": np.arange(1, 7).reshape(6, 1),
        "corners_mm": _corners_mm(np.array([300.0, 200.0, 0.0]), rot, 200.0, 300.0)[:, :, None],
        "origin_mm": np.array([[0.0], [0.0], [-40.0]]),
        "analogs": np.tile(np.array([[0.0], [0.0], [500.0], [0.0], [0.0], [0.0]]), (1, 2 * PER_FRAME)),
        "units": ["N", "N", "N", "Nmm", "Nmm", "Nmm"],
    }
    params.update(edits)
    return _write_c3d(tmp_path / "bad.c3d", **params)


@pytest.mark.parametrize(
    ("edits", "message"),
    [
        ({"types": [5]}, r"force plate 1: type 5 is not supported \(types 1-4 are\)"),
        ({"types": [0]}, r"force plate 1: type 0 is not supported"),
        ({"channel": np.array([[1], [2], [3], [4], [5], [9]])}, r"CHANNEL \[1, 2, 3, 4, 5, 9\] names a missing analog"),
        ({"channel": np.array([[1], [2], [0], [4], [5], [6]])}, r"names a missing analog channel \(the file has 6\)"),
        ({"types": [3]}, r"type 3 needs 8 FORCE_PLATFORM:CHANNEL entries per plate; the file gives 6"),
        ({"types": [4]}, r"type 4 needs FORCE_PLATFORM:CAL_MATRIX"),
        ({"types": [2, 2]}, r"CHANNEL describe fewer plates than USED = 2"),
        ({"units": ["N", "N", "N", "Nmm", "Nmm", "lbf.in"]}, r"unknown moment unit 'lbf.in'"),
    ],
)
def test_bad_plate_description_is_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edits: dict, message: str
) -> None:
    path = _type2_file(tmp_path, **edits)
    with pytest.raises(LabFileError, match=message):
        read_c3d(path)
    assert main(["import", str(path), "--out", str(tmp_path / "bag")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "bad.c3d" in err
