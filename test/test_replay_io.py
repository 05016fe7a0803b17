"""Issue 11, replay IO: field-skipping CDR readers, output bytes from templates, streamed output.

Every fast path is checked against the generic rosbags path it replaces: the same measurements
to the bit, the same output bytes, and a whole replay's output bag byte for byte equal to the
bag the rosbags path (decode every message with the type store, build every output message,
serialise it) writes from the same recording.
"""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore

from biomech_ekf.bag.estimates import ESTIMATED_MARKERS, JOINT_STATE_FULL, JOINT_STATE_STD, JOINT_STATES
from biomech_ekf.bag.reader import BagReader, iter_raw
from biomech_ekf.measurements import Estimate, Measurement
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import fast_cdr
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.msgs.cdr_templates import (
    EstimateEncoder,
    JointStateEncoder,
    JointTrajectoryEncoder,
    MarkerArrayEncoder,
)
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.pipeline import replay as replay_module
from biomech_ekf.pipeline.replay import replay_bag
from biomech_ekf.simulation import SimulationConfig, simulate_session, write_session_bag


@pytest.fixture(scope="module")
def full_bag(tmp_path_factory: pytest.TempPathFactory, full_body_model: BodyModel):
    """1.5 s of the full body (47 markers, dropouts sent as DELETE; 13 IMUs) and its gyro biases."""
    session = simulate_session(
        full_body_model, SimulationConfig(duration_s=1.5, still_s=0.4, onset_s=0.3, seed=5, dropout_probability=0.05)
    )
    bag = write_session_bag(session, full_body_model, tmp_path_factory.mktemp("io") / "bag", occluded_as_delete=True)
    return bag, session.gyro_biases


def _same(a: Measurement, b: Measurement) -> None:
    assert type(a) is type(b)
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert x == y, f.name


def _rosbags_measurements(path: Path) -> list[tuple[float, Measurement]]:
    """What the reader gave before the fast path: every message decoded by the type store."""
    out = []
    for topic, msgtype, log_ns, raw in iter_raw(path):
        msg = ts.deserialize(raw, msgtype)
        if msgtype == ts.MARKER_ARRAY:
            out.append((log_ns / cv.NS_PER_S, cv.marker_frame_from_marker_array(msg, arrival_s=log_ns / cv.NS_PER_S)))
        elif msgtype == ts.IMU:
            out.append((log_ns / cv.NS_PER_S, cv.imu_sample_from_imu(msg, source=topic)))
    return out


def test_templates_give_the_typestore_bytes() -> None:
    rng = np.random.default_rng(1)
    names = ["pelvis_tx", "q", "ünïcødé_joint", "knee_r"]
    js, jt = JointStateEncoder(names), JointTrajectoryEncoder(names, frame_id="world")
    for stamp in (0.0, 1.5, 1234.000000123, -0.25, 1.7e9 + 0.125):
        for sizes in ((4, 4, 4), (4, 0, 4), (4, 4, 0), (4, 0, 0)):
            p, v, e = (rng.normal(size=n) if n else None for n in sizes)
            assert js.encode(stamp, p, v, e) == ts.serialize(cv.joint_state_truth_msg(stamp, names, p, v, e))
            a = rng.normal(size=4)
            expected = cv.joint_trajectory_truth_msg(stamp, names, p, v, a, e, frame_id="world")
            assert jt.encode(stamp, p, v, a, e) == ts.serialize(expected)
    with pytest.raises(ValueError, match="velocity has 3 values"):
        js.encode(1.0, np.zeros(4), np.zeros(3))

    encoder = MarkerArrayEncoder("vicon_world")
    for labels in (["LASI", "RASI", "ünï", "", "x" * 7], ["A"], [f"M{i}" for i in range(47)], []):
        for k in range(3):
            pos = rng.normal(size=(len(labels), 3))
            pos[rng.random(len(labels)) < 0.3, k] = np.nan  # occluded rows: DELETE with a zero pose
            stamp = 3.25 + k * 0.01
            assert encoder.encode(stamp, labels, pos) == ts.serialize(
                cv.marker_array_msg(stamp, labels, pos, "vicon_world")
            )
    with pytest.raises(ValueError, match="2 labels but 1 positions"):
        encoder.encode(1.0, ["a", "b"], np.zeros((1, 3)))


def test_the_estimate_encoder_gives_the_bytes_of_the_conversions_messages() -> None:
    """What the node publishes and replay writes: each output topic's bytes equal the typestore's
    serialisation of the conversions' message, with and without the std of q̇ and τ."""
    rng = np.random.default_rng(3)
    encoder = EstimateEncoder("vicon_world")
    for names in (("pelvis_tx", "ünï_knee"), ("a", "b", "c")):
        n = len(names)
        for with_std in (True, False):
            estimate = Estimate(
                stamp_s=float(rng.uniform(0.0, 100.0)),
                coordinate_names=names,
                position=rng.normal(size=n),
                velocity=rng.normal(size=n),
                acceleration=rng.normal(size=n),
                effort=rng.normal(size=n),
                position_std=rng.uniform(size=n),
                marker_labels=("LASI", "RASI"),
                marker_positions_m=np.array([[0.1, 0.2, 0.3], [np.nan, 0.0, 1.0]]),
                velocity_std=rng.uniform(size=n) if with_std else np.zeros(0),
                effort_std=rng.uniform(size=n) if with_std else np.zeros(0),
            )
            assert encoder.joint_states(estimate) == ts.serialize(cv.joint_state_msg(estimate))
            assert encoder.joint_state_full(estimate) == ts.serialize(cv.joint_trajectory_msg(estimate))
            assert encoder.joint_state_std(estimate) == ts.serialize(cv.joint_state_std_msg(estimate))
            expected = cv.marker_array_msg(
                estimate.stamp_s, ("LASI", "RASI"), estimate.marker_positions_m, "vicon_world"
            )
            assert encoder.estimated_markers(estimate) == ts.serialize(expected)


def _xyz(point) -> tuple[float, float, float]:
    return (point.x, point.y, point.z)


def _marker_fields(msg) -> list[tuple]:
    """What the conversion reads of each marker (the position as an (x, y, z) tuple)."""
    return [
        (
            m.header.stamp.sec,
            m.header.stamp.nanosec,
            m.header.frame_id,
            m.ns,
            m.id,
            m.action,
            m.text,
            _xyz(m.pose.position),
        )
        for m in msg.markers
    ]


def test_the_marker_reader_s_remembered_layouts_give_the_typestore_s_fields() -> None:
    """A marker laid out as an earlier one is read from that layout: another label of the same
    length, another frame, other sequence contents, another position in the array (alignment)
    must be parsed afresh, and every message read gives the typestore's fields."""
    rng = np.random.default_rng(4)
    fast_cdr._RECORDS.clear()
    fast_cdr._LAYOUTS.clear()
    messages = []
    label_sets = (["LASI", "RASI"], ["LASJ", "RASI"], ["RASI", "LASI"], ["A", "RASI"], ["ABCDE", "RASI", "LASI"])
    for labels, frame in ((labels, "world") for labels in label_sets):
        for k in range(3):  # stamps, positions and DELETE actions change; the layout does not
            positions = rng.normal(size=(len(labels), 3))
            positions[k % 2, 0] = np.nan if k == 2 else positions[k % 2, 0]
            messages.append(cv.marker_array_msg(10.0 + 0.01 * k, labels, positions, frame))
        messages.append(cv.marker_array_msg(11.0, labels, rng.normal(size=(len(labels), 3)), "wrld2"))  # same length
    pair = cv.marker_array_msg(12.0, ["A", "RASI"], rng.normal(size=(2, 3)), "world")
    first, second = pair.markers
    point = first.pose.position
    variants = [
        [replace(first, points=[replace(point, x=x)]), second]
        for x in (0.5, 0.25)  # a sequence's content
    ]
    variants.append([replace(first, points=[point, point]), second])  # its length: the next marker moves
    variants.append([replace(first, mesh_resource="abcd"), second])  # the next marker 4 bytes off its alignment
    variants.append([first, replace(second, text="RASX")])  # the text after frame_locked, the label kept
    messages += [replace(pair, markers=markers) for markers in variants]
    messages.append(cv.marker_array_msg(13.0, [], np.zeros((0, 3)), "world"))
    for msg in messages:
        raw = ts.serialize(msg)
        view, typed = fast_cdr.marker_array_view(raw), ts.deserialize(raw, ts.MARKER_ARRAY)
        assert _marker_fields(view) == _marker_fields(typed)
        fast, slow = (cv.marker_frame_from_marker_array(m, arrival_s=1.0) for m in (view, typed))  # columns / markers
        assert (fast.stamp_s, fast.labels, fast.frame_id) == (slow.stamp_s, slow.labels, slow.frame_id)
        np.testing.assert_array_equal(fast.positions_m, slow.positions_m)
    assert len(fast_cdr._RECORDS) >= 4  # the layouts were remembered (and read from)
    assert len(fast_cdr._LAYOUTS) >= 4  # and the whole messages' (the repeated frames read at their offsets)


def test_the_fast_imu_reader_gives_the_typestore_s_sample() -> None:
    rng = np.random.default_rng(2)
    for frame_id in ("", "i", "imu", "thigh_imu", "ünï_ImU_12345"):  # every alignment after the string
        no_orientation = cv.imu_msg(12.000000007, frame_id, rng.normal(size=3), rng.normal(size=3), 0.01, (1, 2, 3))
        with_orientation = replace(
            no_orientation,
            orientation=replace(no_orientation.orientation, x=0.0, y=0.6, z=0.0, w=0.8),
            orientation_covariance=np.arange(9.0),
            angular_velocity_covariance=np.zeros(9),
        )
        for msg in (no_orientation, with_orientation):
            raw = ts.serialize(msg)
            expected = cv.imu_sample_from_imu(ts.deserialize(raw, ts.IMU), source="/imu")
            _same(cv.imu_sample_from_imu(fast_cdr.imu_view(raw), source="/imu"), expected)
            _same(cv.imu_sample_from_imu(fast_cdr.imu_view(raw + b"\x00" * 3), source="/imu"), expected)
    with pytest.raises(ValueError, match="truncated"):
        fast_cdr.imu_view(raw[:-8])


def test_replay_reads_with_the_fast_readers_and_gets_the_same_measurements(full_bag) -> None:
    path, _ = full_bag
    with BagReader(path) as bag:
        kinds = {c.msgtype: bag._measurement_decoder(c) for c in bag.reader.connections}
        assert kinds[ts.MARKER_ARRAY] is fast_cdr.marker_array_view and kinds[ts.IMU] is fast_cdr.imu_view
        got = list(bag.read_measurements("/markers"))
    expected = _rosbags_measurements(path)
    assert len(got) == len(expected) > 1000
    assert any(np.isnan(m.positions_m).any() for _, m in got if hasattr(m, "labels"))  # dropouts are in
    for (t, a), (s, b) in zip(got, expected, strict=True):
        assert t == s
        _same(a, b)


def test_a_marker_array_of_another_layout_is_decoded_by_its_own_definition(tmp_path: Path) -> None:
    """A Foxy MarkerArray (no texture, uv_coordinates, mesh_file) must not go through the Jazzy reader."""
    foxy = get_typestore(Stores.ROS2_FOXY)
    Marker = foxy.types["visualization_msgs/msg/Marker"]
    jazzy = cv.marker_array_msg(2.5, ["LASI", "RASI"], [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]], "world").markers
    keep = {f.name for f in fields(Marker)}
    msg = foxy.types["visualization_msgs/msg/MarkerArray"](
        markers=[Marker(**{k: v for k, v in vars(m).items() if k in keep}) for m in jazzy]
    )
    path = tmp_path / "foxy"
    with Writer(path, version=9) as writer:
        conn = writer.add_connection("/markers", "visualization_msgs/msg/MarkerArray", typestore=foxy)
        writer.write(conn, 2_500_000_000, foxy.serialize_cdr(msg, "visualization_msgs/msg/MarkerArray"))
    with BagReader(path) as bag:
        assert bag._measurement_decoder(bag.reader.connections[0]) is not fast_cdr.marker_array_view
        (_, frame), *_ = list(bag.read_measurements("/markers"))
        assert not bag.rejected
    assert frame.labels == ("LASI", "RASI") and frame.stamp_s == 2.5
    np.testing.assert_array_equal(frame.positions_m, [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])


def test_a_streamed_replay_writes_the_bag_the_rosbags_path_writes(
    full_bag, full_body_model: BodyModel, tmp_path: Path
) -> None:
    path, biases = full_bag
    config = PipelineConfig(variant=Variant.FULL)
    result = replay_bag(path, full_body_model, config, biases, out=tmp_path / "out")
    assert result.estimates == [] and result.count > 100  # streamed, not kept

    pipeline = Pipeline(full_body_model, config, biases)  # the rosbags path, message by message
    estimates = []
    for arrival_s, measurement in _rosbags_measurements(path):
        estimates += pipeline.push(measurement, arrival_s)
    estimates += pipeline.flush()
    expected = []
    for e in estimates:
        expected += [
            (JOINT_STATES, ts.serialize(cv.joint_state_msg(e))),
            (JOINT_STATE_FULL, ts.serialize(cv.joint_trajectory_msg(e))),
            (JOINT_STATE_STD, ts.serialize(cv.joint_state_std_msg(e))),
            (
                ESTIMATED_MARKERS,
                ts.serialize(cv.marker_array_msg(e.stamp_s, e.marker_labels, e.marker_positions_m, "world")),
            ),
        ]
    got = [(topic, raw) for topic, _, _, raw in iter_raw(tmp_path / "out")]
    assert len(got) == len(expected) == 4 * result.count
    assert sorted(got) == sorted(expected)  # identical bytes: identical numbers (not only to 1e-9)
    ns = [log_ns for *_, log_ns, _ in iter_raw(tmp_path / "out", [JOINT_STATES])]
    assert ns == [cv.ns_from_seconds(e.stamp_s) for e in estimates]

    lean = replay_bag(path, full_body_model, config, biases, out=tmp_path / "lean", estimated_markers=False)
    with BagReader(tmp_path / "lean") as bag:
        assert ESTIMATED_MARKERS not in bag.contents.topics
        assert bag.contents.topics[JOINT_STATES].count == lean.count == result.count


def test_a_failed_replay_leaves_no_output_bag(
    full_bag, full_body_model: BodyModel, tmp_path: Path, monkeypatch
) -> None:
    path, biases = full_bag
    pushes = 0
    real_push = Pipeline.push

    def failing_push(self, measurement, arrival_s):
        nonlocal pushes
        pushes += 1
        if pushes == 1500:  # well after the first estimates were written
            raise RuntimeError("simulated crash")
        return real_push(self, measurement, arrival_s)

    monkeypatch.setattr(replay_module.Pipeline, "push", failing_push)
    with pytest.raises(RuntimeError, match="simulated crash"):
        replay_bag(path, full_body_model, PipelineConfig(variant=Variant.FULL), biases, out=tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_run_measurements_is_push_then_flush_and_the_replay_runs_it(rigid_bag: Path, rigid_body_model) -> None:
    """The library half of replay: any (arrival, measurement) stream, no bag needed."""
    from biomech_ekf.pipeline.replay import run_measurements

    config = PipelineConfig(variant=Variant.FULL)
    stream = _rosbags_measurements(rigid_bag)
    pipeline = Pipeline(rigid_body_model, config)
    expected = []
    for arrival_s, measurement in stream:
        expected += pipeline.push(measurement, arrival_s)
    expected += pipeline.flush()

    got: list = []
    counts = run_measurements(Pipeline(rigid_body_model, config), iter(stream), got.append)
    assert counts.count == len(got) == len(expected) > 100
    assert [e.stamp_s for e in got] == [e.stamp_s for e in expected]
    assert all(np.array_equal(a.position, b.position) for a, b in zip(got, expected, strict=True))
    assert counts.span_s == expected[-1].stamp_s - expected[0].stamp_s

    replayed = replay_bag(rigid_bag, rigid_body_model, config)
    assert replayed.count == counts.count and replayed.span_s == counts.span_s and replayed.invalid_messages == {}
    assert [e.stamp_s for e in replayed.estimates] == [e.stamp_s for e in got]
