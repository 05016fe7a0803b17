"""Round trips through real rosbag2 files, stamps, and builders checked against rclpy's types."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.bag.reader import (
    BagReader,
    bag_contents,
    check_marker_units,
    iter_raw,
    read_measurements,
    read_topic,
    topic_types,
)
from biomech_ekf.bag.writer import BagWriter
from biomech_ekf.errors import BagError, MeasurementError
from biomech_ekf.measurements import Estimate, ImuSample, MarkerFrame, WrenchSample
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import typestore as ts

T0_NS = 1_700_000_000_123_456_789  # epoch-scale stamp: floats cannot hold it exactly


def _cls(name: str):
    return ts.message_class(name)


def _time(ns: int):
    return cv.stamp_from_ns(ns)


def _raw_marker(label_ns: str, text: str, xyz, action: int = 0, stamp_ns: int = T0_NS, idx=0):
    """A visualization_msgs/Marker via the builder, then edited (ns/text/action/pose)."""
    arr = cv.marker_array_msg(_time(stamp_ns), [text or "x"], [xyz], "world")
    m = arr.markers[0]
    m.ns, m.text, m.action, m.id = label_ns, text, action, idx
    p = m.pose.position
    p.x, p.y, p.z = (float(v) for v in xyz)
    return m


def _marker_array():
    markers = [
        _raw_marker("LASI", "", (0.1, 0.2, 0.9)),
        _raw_marker("RASI", "", (np.nan, 0.2, 0.9), idx=1),  # NaN → occluded
        _raw_marker("", "LPSI", (0.1, -0.1, 0.95), idx=2),  # label from text
        _raw_marker("RPSI", "", (0.3, -0.1, 0.95), action=2, idx=3),  # DELETE → occluded
        _raw_marker("STRN", "", (0.0, 0.0, 0.0), idx=4),  # zero → occluded if asked
        _raw_marker("C7", "", (0.2, 0.0, 1.4), action=3, idx=5),  # DELETEALL → occluded
    ]
    return _cls(ts.MARKER_ARRAY)(markers=markers)


def _write_bag(path: Path, storage: str = "sqlite3") -> None:
    with BagWriter(path, storage=storage) as bag:
        bag.write("/markers", T0_NS, _marker_array())
        bag.write(
            "/imu/pelvis",
            T0_NS + 1_000_000,
            cv.imu_msg(
                _time(T0_NS + 500_000),
                "pelvis_imu",
                (0.1, -0.2, 0.3),
                (0.0, 0.1, 9.81),
                gyro_std=0.01,
                accel_std=(0.1, 0.2, 0.3),
            ),
        )
        no_cov = cv.imu_msg(_time(T0_NS + 2_000_000), "thigh_imu", (1.0, 2.0, 3.0), (4, 5, 6))
        no_cov.orientation_covariance[0] = 0.0
        q = no_cov.orientation
        q.x, q.y, q.z, q.w = 0.0, 0.0, 0.6, 0.8
        bag.write("/imu/thigh", T0_NS + 2_000_000, no_cov)
        bag.write(
            "/plate1",
            T0_NS + 3_000_000,
            cv.wrench_stamped_msg(_time(T0_NS + 3_000_000), "fp1", (1.0, 2.0, 700.0), (0.1, 0, 0)),
        )
        bag.write(
            "/truth/joint_states",
            T0_NS + 4_000_000,
            cv.joint_state_truth_msg(_time(T0_NS + 4_000_000), ["q0", "q1"], [0.1, 0.2], [1.0, 2.0], [3.0, 4.0]),
        )


def test_round_trip_through_bag(tmp_path: Path) -> None:
    path = tmp_path / "bag"
    _write_bag(path)
    contents = bag_contents(path)
    assert contents.topic_types == {
        "/markers": ts.MARKER_ARRAY,
        "/imu/pelvis": ts.IMU,
        "/imu/thigh": ts.IMU,
        "/plate1": ts.WRENCH_STAMPED,
        "/truth/joint_states": ts.JOINT_STATE,
    }
    assert contents.storage == "sqlite3" and contents.message_count == 5
    assert all(s.known for s in contents.topics.values())

    got = list(read_measurements(path, wrench_topics={"/plate1": "left"}, zero_is_occluded=True))
    assert [round(t * 1e3 - T0_NS / 1e6, 3) for t, _ in got] == [0.0, 1.0, 2.0, 3.0]
    (_, mf), (_, imu1), (_, imu2), (_, wr) = got

    assert isinstance(mf, MarkerFrame)
    assert mf.labels == ("LASI", "RASI", "LPSI", "RPSI", "STRN", "C7")
    assert mf.frame_id == "world" and mf.stamp_s == T0_NS / 10**9
    np.testing.assert_array_equal(mf.positions_m[0], [0.1, 0.2, 0.9])
    np.testing.assert_array_equal(mf.positions_m[2], [0.1, -0.1, 0.95])
    assert np.isnan(mf.positions_m[[1, 3, 4, 5]]).all()

    assert isinstance(imu1, ImuSample) and imu1.source == "/imu/pelvis"
    assert imu1.frame_id == "pelvis_imu" and imu1.orientation_xyzw is None
    np.testing.assert_array_equal(imu1.angular_velocity_rad_s, [0.1, -0.2, 0.3])
    np.testing.assert_array_equal(imu1.linear_acceleration_m_s2, [0.0, 0.1, 9.81])
    np.testing.assert_allclose(imu1.angular_velocity_covariance, np.eye(3) * 1e-4)
    np.testing.assert_allclose(imu1.linear_acceleration_covariance, np.diag([0.01, 0.04, 0.09]))
    assert imu1.stamp_s == (T0_NS + 500_000) / 10**9

    assert isinstance(imu2, ImuSample) and imu2.source == "/imu/thigh"
    assert imu2.angular_velocity_covariance is None and imu2.linear_acceleration_covariance is None
    np.testing.assert_array_equal(imu2.orientation_xyzw, [0.0, 0.0, 0.6, 0.8])

    assert isinstance(wr, WrenchSample) and wr.plate == "left" and wr.frame_id == "fp1"
    np.testing.assert_array_equal(wr.force_n, [1.0, 2.0, 700.0])
    np.testing.assert_array_equal(wr.torque_nm, [0.1, 0.0, 0.0])

    # without zero_is_occluded the (0, 0, 0) marker is visible; only selected IMUs are read
    got = list(read_measurements(path, imu_topics=["/imu/thigh"]))
    assert [type(m) for _, m in got] == [MarkerFrame, ImuSample]
    np.testing.assert_array_equal(got[0][1].positions_m[4], [0.0, 0.0, 0.0])

    # truth topic, stamps exact to the nanosecond
    ((stamp, js),) = read_topic(path, "/truth/joint_states")
    assert cv.ns_from_stamp(js.header.stamp) == T0_NS + 4_000_000
    assert stamp == (T0_NS + 4_000_000) / 10**9
    np.testing.assert_array_equal(js.effort, [3.0, 4.0])

    raw = list(iter_raw(path))
    assert [r[2] for r in raw] == [T0_NS + k * 1_000_000 for k in range(5)]
    topic, msgtype, _, data = raw[0]
    assert (topic, msgtype) == ("/markers", ts.MARKER_ARRAY)
    assert data == ts.serialize(_marker_array())


def test_mocap4r2_markers_and_mcap(tmp_path: Path) -> None:
    path = tmp_path / "mcap_bag"
    msg = cv.mocap4r2_markers_msg(
        _time(T0_NS), ["A", "B", ""], [[0.1, 0.2, 0.3], [0, 0, 0], [np.nan, 1, 1]], "mocap", 7
    )
    msg.markers[1].id_type = cv.MOCAP4R2_USE_INDEX
    msg.markers[1].marker_index = 42
    with BagWriter(path, storage="mcap") as bag:
        bag.add_topic("/mocap", ts.MOCAP4R2_MARKERS)
        bag.add_topic("/mocap", ts.MOCAP4R2_MARKERS)  # idempotent
        bag.write("/mocap", T0_NS, msg)
    assert topic_types(path) == {"/mocap": ts.MOCAP4R2_MARKERS}
    assert bag_contents(path).storage == "mcap"
    ((t, mf),) = list(read_measurements(path, marker_topic="/mocap", zero_is_occluded=True))
    assert t == T0_NS / 10**9 and mf.stamp_s == T0_NS / 10**9 and mf.frame_id == "mocap"
    assert mf.labels == ("A", "42", "2")
    np.testing.assert_array_equal(mf.positions_m[0], [0.1, 0.2, 0.3])
    assert np.isnan(mf.positions_m[1:]).all()
    ((_, back),) = read_topic(path, "/mocap")
    assert back.frame_number == 7 and cv.ns_from_stamp(back.header.stamp) == T0_NS


def test_stamps_exact() -> None:
    for ns in (0, 1, 999_999_999, T0_NS, -1, -250_000_000, -1_000_000_001):
        stamp = cv.stamp_from_ns(ns)
        assert 0 <= stamp.nanosec < 1_000_000_000 and cv.ns_from_stamp(stamp) == ns
    s = cv.stamp_from_ns(-250_000_000)
    assert (s.sec, s.nanosec) == (-1, 750_000_000)
    assert cv.seconds_from_stamp(s) == -0.25
    for t in (0.0, 12.345678901, 1e-9, -0.25, -3.000000001, 3600.000000007, 4e6 + 1e-9):
        stamp = cv.stamp_from_seconds(t)
        assert 0 <= stamp.nanosec < 1_000_000_000
        assert cv.ns_from_stamp(stamp) == round(t * 1e9)
        assert cv.seconds_from_stamp(stamp) == t
    s = cv.stamp_from_seconds(0.9999999996)  # rounds up into the next second
    assert (s.sec, s.nanosec) == (1, 0)
    s = cv.stamp_from_seconds(1_700_000_000.5)
    assert (s.sec, s.nanosec) == (1_700_000_000, 500_000_000)
    with pytest.raises(ValueError):
        cv.stamp_from_seconds(float("nan"))
    with pytest.raises(ValueError):
        cv.stamp_from_seconds(2.0**31)


def _estimate() -> Estimate:
    return Estimate(
        stamp_s=12.345678901,
        coordinate_names=("pelvis_tx", "hip_flexion_r"),
        position=np.array([0.1, 0.2]),
        velocity=np.array([1.0, -2.0]),
        acceleration=np.array([3.0, 4.5]),
        effort=np.array([10.0, -20.0]),
        position_std=np.array([0.01, 0.02]),
    )


def _rclpy_round_trip(msg, msgtype: str, rclpy_cls):
    from rclpy.serialization import deserialize_message, serialize_message

    raw = ts.serialize(msg, msgtype)
    out = deserialize_message(raw, rclpy_cls)
    # and the other way round: rclpy's bytes decode with the Jazzy type store
    back = ts.deserialize(serialize_message(out), msgtype)
    assert ts.serialize(back, msgtype) == raw
    return out


def _stamp_of(rclpy_header) -> int:
    return rclpy_header.stamp.sec * 1_000_000_000 + rclpy_header.stamp.nanosec


def test_builders_match_rclpy_types() -> None:
    pytest.importorskip("rclpy")
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import Imu, JointState
    from trajectory_msgs.msg import JointTrajectory
    from visualization_msgs.msg import MarkerArray

    est = _estimate()
    js = _rclpy_round_trip(cv.joint_state_msg(est, "world"), ts.JOINT_STATE, JointState)
    assert list(js.name) == list(est.coordinate_names) and js.header.frame_id == "world"
    assert _stamp_of(js.header) == 12_345_678_901
    np.testing.assert_array_equal(js.position, est.position)
    np.testing.assert_array_equal(js.velocity, est.velocity)
    np.testing.assert_array_equal(js.effort, est.effort)

    jt = _rclpy_round_trip(cv.joint_trajectory_msg(est), ts.JOINT_TRAJECTORY, JointTrajectory)
    assert list(jt.joint_names) == list(est.coordinate_names) and len(jt.points) == 1
    pt = jt.points[0]
    assert _stamp_of(jt.header) == 12_345_678_901
    assert (pt.time_from_start.sec, pt.time_from_start.nanosec) == (0, 0)
    for got, want in zip(
        (pt.positions, pt.velocities, pt.accelerations, pt.effort),
        (est.position, est.velocity, est.acceleration, est.effort),
        strict=True,
    ):
        np.testing.assert_array_equal(got, want)

    truth = cv.joint_trajectory_truth_msg(1.5, ["a"], [1.0], [2.0], [3.0], [4.0])
    jt = _rclpy_round_trip(truth, ts.JOINT_TRAJECTORY, JointTrajectory)
    assert list(jt.points[0].accelerations) == [3.0]

    js = _rclpy_round_trip(cv.joint_state_truth_msg(2.0, ["a", "b"], [1, 2]), ts.JOINT_STATE, JointState)
    assert list(js.position) == [1.0, 2.0] and len(js.velocity) == 0

    pos = np.array([[0.1, 0.2, 0.3], [np.nan, np.nan, np.nan]])
    ma = _rclpy_round_trip(
        cv.marker_array_msg(
            3.25, ["LASI", "RASI"], pos, "world", ns_prefix="est/", color=(1.0, 0.0, 0.0, 0.5), scale_m=0.03
        ),
        ts.MARKER_ARRAY,
        MarkerArray,
    )
    m0, m1 = ma.markers
    assert (m0.ns, m0.id, m0.type, m0.action, m0.text) == ("est/LASI", 0, 2, 0, "LASI")
    assert (m1.ns, m1.id, m1.action) == ("est/RASI", 1, 2)
    assert (m0.pose.position.x, m0.pose.position.y, m0.pose.position.z) == (0.1, 0.2, 0.3)
    assert m0.pose.orientation.w == 1.0 and m0.scale.x == 0.03 and m0.color.a == 0.5
    assert m0.header.frame_id == "world" and _stamp_of(m0.header) == 3_250_000_000

    imu = _rclpy_round_trip(cv.imu_msg(4.0, "imu1", (1, 2, 3), (4, 5, 6), 0.5, None), ts.IMU, Imu)
    assert imu.orientation_covariance[0] == -1.0
    assert list(imu.angular_velocity_covariance) == [0.25, 0, 0, 0, 0.25, 0, 0, 0, 0.25]
    assert not any(imu.linear_acceleration_covariance)
    assert (imu.linear_acceleration.x, imu.linear_acceleration.z) == (4.0, 6.0)

    wr = _rclpy_round_trip(cv.wrench_stamped_msg(5.0, "fp", (1, 2, 3), (4, 5, 6)), ts.WRENCH_STAMPED, WrenchStamped)
    assert (wr.wrench.force.z, wr.wrench.torque.x, wr.header.frame_id) == (3.0, 4.0, "fp")

    diag = cv.diagnostic_array_msg(
        6.0, [("fusion", 1, "slow", {"rate_hz": "99.5"}), ("bag", 0, "ok", {})], hardware_id="x"
    )
    da = _rclpy_round_trip(diag, ts.DIAGNOSTIC_ARRAY, DiagnosticArray)
    s0, s1 = da.status
    assert (s0.name, s0.level, s0.message, s0.hardware_id) == ("fusion", b"\x01", "slow", "x")
    assert [(kv.key, kv.value) for kv in s0.values] == [("rate_hz", "99.5")]
    assert (s1.name, s1.level, list(s1.values)) == ("bag", b"\x00", [])


def test_marker_array_builder_reads_back() -> None:
    labels = ["A", "B"]
    pos = np.array([[0.1, 0.2, 0.3], [np.nan, 0.0, 0.0]])
    mf = cv.marker_frame_from_marker_array(cv.marker_array_msg(1.0, labels, pos, "w"))
    assert mf.labels == ("A", "B") and mf.stamp_s == 1.0
    np.testing.assert_array_equal(mf.positions_m[0], pos[0])
    assert np.isnan(mf.positions_m[1]).all()


def test_conversion_errors() -> None:
    with pytest.raises(MeasurementError, match="no marker"):  # without an arrival time it has no stamp
        cv.marker_frame_from_marker_array(_cls(ts.MARKER_ARRAY)(markers=[]))
    dup = cv.marker_array_msg(1.0, ["A", "A"], np.zeros((2, 3)) + 0.1, "w")
    with pytest.raises(MeasurementError, match="more than once"):
        cv.marker_frame_from_marker_array(dup)
    mixed = cv.marker_array_msg(1.0, ["A", "B"], np.zeros((2, 3)) + 0.1, "w")
    mixed.markers[1].header.frame_id = "other"
    with pytest.raises(MeasurementError, match="mixes frames"):
        cv.marker_frame_from_marker_array(mixed)
    imu = cv.imu_msg(1.0, "i", (0, 0, 0), (0, 0, 9.8))
    imu.angular_velocity_covariance[0] = -1.0
    with pytest.raises(MeasurementError, match="not provided"):
        cv.imu_sample_from_imu(imu)
    imu = cv.imu_msg(1.0, "i", (np.nan, 0, 0), (0, 0, 9.8))
    with pytest.raises(MeasurementError, match="non-finite"):
        cv.imu_sample_from_imu(imu)


def test_reader_errors(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="does not exist"):
        bag_contents(tmp_path / "nope")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(BagError, match="not a rosbag2"):
        bag_contents(tmp_path / "empty_dir")
    path = tmp_path / "bag"
    _write_bag(path)
    with pytest.raises(BagError, match=r"marker topic '/mocap' is not in bag.*/imu/pelvis"):
        read_measurements(path, marker_topic="/mocap")
    with pytest.raises(BagError, match="has type"):
        read_measurements(path, marker_topic="/plate1")
    with pytest.raises(BagError, match="is not in bag"):
        read_measurements(path, wrench_topics={"/plate9": "x"})
    with pytest.raises(BagError, match="needs IMUs"):
        read_measurements(path, imu_topics=[], require_imus=True)
    with pytest.raises(BagError, match="not in bag"):
        iter_raw(path, ["/nothing"])
    with pytest.raises(BagError, match="not in bag"):
        read_topic(path, "/nothing")
    # a storage file path opens its bag directory
    db3 = next(path.glob("*.db3"))
    assert bag_contents(db3).path == path


def test_writer_errors(tmp_path: Path) -> None:
    path = tmp_path / "exists"
    path.mkdir()
    with pytest.raises(BagError, match="exists already"):
        BagWriter(path)
    with BagWriter(tmp_path / "new") as bag:
        bag.add_topic("/a", ts.IMU)
        with pytest.raises(BagError, match="was added with type"):
            bag.add_topic("/a", ts.JOINT_STATE)
        with pytest.raises(BagError, match="not in the Jazzy type store"):
            bag.add_topic("/b", "nope_msgs/msg/Nope")
        with pytest.raises(BagError, match="has not been added"):
            bag.write_raw("/c", 0, b"")


def test_millimetre_markers(tmp_path: Path) -> None:
    mm = MarkerFrame(1.0, ("A", "B"), np.array([[100.0, 250.0, 900.0], [np.nan] * 3]))
    with pytest.raises(BagError, match="millimetres"):
        check_marker_units(mm)
    check_marker_units(MarkerFrame(1.0, ("A",), np.array([[0.1, 0.25, 0.9]])))
    check_marker_units(MarkerFrame(1.0, ("A",), np.full((1, 3), np.nan)))

    path = tmp_path / "mm"
    with BagWriter(path) as bag:
        bag.write("/markers", 1.0, cv.marker_array_msg(1.0, ["A"], [[np.nan] * 3], "w"))
        bag.write("/markers", 2.0, cv.marker_array_msg(2.0, ["A"], [[120.0, 340.0, 1500.0]], "w"))
    it = read_measurements(path)
    assert next(it)[0] == 1.0  # no visible marker yet: nothing to check
    with pytest.raises(BagError, match="millimetres"):
        next(it)
    assert len(list(read_measurements(path, check_units=False))) == 2


def test_invalid_messages_are_rejected_and_counted(tmp_path: Path) -> None:
    path = tmp_path / "bad"
    good = cv.imu_msg(1.0, "i", (0, 0, 0), (0, 0, 9.8))
    bad = cv.imu_msg(2.0, "i", (np.nan, 0, 0), (0, 0, 9.8))
    with BagWriter(path) as bag:
        bag.write("/m", 0.5, _cls(ts.MARKER_ARRAY)(markers=[]))
        bag.write("/imu", 1.0, good)
        bag.write("/imu", 2.0, bad)
    with BagReader(path) as reader:
        got = list(reader.read_measurements(marker_topic="/m", require_imus=True))
        assert [t for t, _ in got] == [0.5, 1.0]  # the empty MarkerArray: an occluded frame at its log time
        frame = got[0][1]
        assert isinstance(frame, MarkerFrame) and frame.labels == () and frame.stamped_at_arrival
        assert frame.stamp_s == 0.5 and frame.positions_m.shape == (0, 3)
        assert reader.rejected == {"/imu": 1}
        assert "non-finite" in reader.last_rejection["/imu"]


def test_live_bytes_path() -> None:
    """rclpy raw bytes ↔ the same conversion functions (the live node's path)."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Imu

    msg = Imu()
    msg.header.frame_id = "imu7"
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, 42
    msg.angular_velocity.x = 0.5
    msg.linear_acceleration.z = 9.81
    msg.orientation_covariance[0] = -1.0
    sample = cv.imu_sample_from_imu(ts.deserialize(serialize_message(msg), ts.IMU), "/imu7")
    assert sample.frame_id == "imu7" and sample.orientation_xyzw is None
    assert sample.angular_velocity_covariance is None
    np.testing.assert_array_equal(sample.angular_velocity_rad_s, [0.5, 0, 0])
    assert sample.stamp_s == 1_700_000_000 + 42e-9


def test_bag_without_definitions(tmp_path: Path) -> None:
    """Bags without embedded definitions decode with the type store; a foreign hash is unknown."""
    import sqlite3

    path = tmp_path / "nodefs"
    FOREIGN = "RIHS01_" + "0" * 64
    with BagWriter(path) as bag:
        bag.write("/imu", 1.0, cv.imu_msg(1.0, "i", (1, 2, 3), (4, 5, 6)))
        bag.write("/imu2", 2.0, cv.imu_msg(2.0, "j", (1, 2, 3), (4, 5, 6)))
    db = sqlite3.connect(path / "nodefs.db3")
    db.execute("delete from message_definitions")
    db.execute("update topics set type_description_hash = ? where name = '/imu2'", (FOREIGN,))
    db.commit()
    db.close()
    meta = path / "metadata.yaml"
    digest = ts.message_definition(ts.IMU)[1]
    text = meta.read_text()
    # the second topic claims a type hash no store knows
    cut = text.index("name: /imu2")
    meta.write_text(text[:cut] + text[cut:].replace(digest, FOREIGN, 1))

    contents = bag_contents(path)
    assert contents.topics["/imu"].known and not contents.topics["/imu2"].known
    got = list(read_measurements(path, marker_topic=None, imu_topics=["/imu"]))
    assert len(got) == 1 and got[0][1].frame_id == "i"
    with pytest.raises(BagError, match="neither recorded in the bag nor known"):
        read_measurements(path, marker_topic=None)
    assert len(list(iter_raw(path))) == 2  # raw replay needs no definition


def test_the_node_s_fast_marker_array_reader_gives_the_typestore_s_frame() -> None:
    """fast_cdr.marker_array_view skips fields; the MarkerFrame must be the same to the bit."""
    from dataclasses import replace

    from biomech_ekf.msgs.fast_cdr import marker_array_view

    rng = np.random.default_rng(4)
    labels = ["LASI", "RASI", "ünïcødé", "", "LKNE"]
    positions = rng.normal(size=(5, 3))
    positions[1] = np.nan  # sent as DELETE
    msg = cv.marker_array_msg(1234.000000123, labels, positions, "vicon_world")
    Point = ts.message_class("geometry_msgs/msg/Point")
    Color = ts.message_class("std_msgs/msg/ColorRGBA")
    UV = ts.message_class("visualization_msgs/msg/UVCoordinate")
    markers = list(msg.markers)
    markers[3] = replace(markers[3], text="from_text", ns="")  # label from text
    markers[4] = replace(  # every variable-length field the reader must skip, non-empty
        markers[4],
        points=[Point(x=1.0, y=2.0, z=3.0)] * 3,
        colors=[Color(r=1.0, g=0.0, b=0.0, a=1.0)] * 2,
        texture_resource="package://x/t.png",
        texture=replace(markers[4].texture, format="png", data=np.arange(7, dtype=np.uint8)),
        uv_coordinates=[UV(u=0.5, v=0.25)],
        mesh_resource="package://x/m.dae",
        mesh_file=replace(markers[4].mesh_file, filename="m.dae", data=np.arange(5, dtype=np.uint8)),
    )
    raw = ts.serialize(replace(msg, markers=markers), ts.MARKER_ARRAY)
    expected = cv.marker_frame_from_marker_array(ts.deserialize(raw, ts.MARKER_ARRAY), zero_is_occluded=True)
    got = cv.marker_frame_from_marker_array(marker_array_view(raw), zero_is_occluded=True)
    assert got.labels == expected.labels == ("LASI", "RASI", "ünïcødé", "from_text", "LKNE")
    assert got.stamp_s == expected.stamp_s and got.frame_id == expected.frame_id == "vicon_world"
    np.testing.assert_array_equal(got.positions_m, expected.positions_m)
    with pytest.raises(ValueError, match=r"truncated|corrupt"):
        marker_array_view(raw[: len(raw) // 2])


def test_an_empty_marker_array_is_an_occluded_frame_stamped_at_arrival() -> None:
    """What a mocap bridge sends when no marker is visible: both readers give the same frame."""
    from biomech_ekf.msgs.fast_cdr import marker_array_view

    raw = ts.serialize(_cls(ts.MARKER_ARRAY)(markers=[]))
    for msg in (ts.deserialize(raw, ts.MARKER_ARRAY), marker_array_view(raw)):
        frame = cv.marker_frame_from_marker_array(msg, arrival_s=12.5)
        assert frame.stamp_s == 12.5 and frame.labels == () and frame.positions_m.shape == (0, 3)
        assert frame.stamped_at_arrival
    visible = cv.marker_frame_from_marker_array(cv.marker_array_msg(1.0, ["A"], [[0.1, 0.2, 0.3]], "w"), arrival_s=9.0)
    assert visible.stamp_s == 1.0 and not visible.stamped_at_arrival  # a header stamp wins
