"""msgs/routes.py: one rule from a message type to its decoder, converter and source key, used by
the fusion node and the calibration node."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.errors import ConfigError
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import routes
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.pipeline.pipeline import Pipeline

RIGID = str(Path(__file__).resolve().parents[1] / "config" / "models" / "rigid_body" / "rigid_body.yaml")
LABELS = ["RB1", "RB2"]
POSITIONS = np.array([[0.1, 0.2, 1.0], [0.0, 0.0, 0.0]])


@pytest.mark.parametrize(
    ("topic", "msgtype", "message", "options", "source"),
    [
        ("/markers", ts.MARKER_ARRAY, cv.marker_array_msg(1.0, LABELS, POSITIONS, "world"), {}, "markers"),
        ("/mocap", ts.MOCAP4R2_MARKERS, cv.mocap4r2_markers_msg(1.0, LABELS, POSITIONS, "world"), {}, "markers"),
        ("/imu/a", ts.IMU, cv.imu_msg(1.0, "a_link", (0, 0, 0), (0, 0, 9.8)), {}, "/imu/a"),
        (
            "/fp/l",
            ts.WRENCH_STAMPED,
            cv.wrench_stamped_msg(1.0, "fp", (0, 0, 700), (0, 0, 0)),
            {"plate": "l"},
            "wrench:l",
        ),
    ],
)
def test_the_route_source_is_the_pipeline_source_of_its_measurements(
    topic: str, msgtype: str, message: object, options: dict, source: str
) -> None:
    route = routes.route(topic, msgtype, zero_is_occluded=True, **options)
    measurement = route.measurement(ts.serialize(message), 5.0)
    assert route.source == source == Pipeline.source_of(measurement)
    assert measurement.stamp_s == 1.0
    if msgtype in ts.MARKER_TYPES:  # zero_is_occluded reaches the converter
        assert np.isnan(measurement.positions_m[1]).all() and np.isfinite(measurement.positions_m[0]).all()


def test_an_empty_marker_array_is_stamped_with_its_arrival() -> None:
    route = routes.route("/markers", ts.MARKER_ARRAY)
    frame = route.measurement(ts.serialize(ts.message_class(ts.MARKER_ARRAY)(markers=[])), 7.25)
    assert frame.stamp_s == 7.25 and frame.stamped_at_arrival and frame.labels == ()


def test_types_without_a_route_and_plateless_wrenches_are_refused() -> None:
    with pytest.raises(ConfigError, match="no input route for type sensor_msgs/msg/JointState"):
        routes.route("/joint_states", ts.JOINT_STATE)
    with pytest.raises(ConfigError, match="needs the force plate"):
        routes.route("/fp", ts.WRENCH_STAMPED)


def _patched_imu_rule(monkeypatch: pytest.MonkeyPatch) -> None:
    """An IMU rule whose source key says it came from this table."""
    rule = routes.RULES[ts.IMU]
    monkeypatch.setitem(
        routes.RULES, ts.IMU, routes._Rule(rule.decode, rule.convert, lambda topic, plate: f"table:{topic}")
    )


def test_both_nodes_subscribe_along_the_table(monkeypatch: pytest.MonkeyPatch, rigid_bag: Path) -> None:
    import ros_harness as rh

    from biomech_ekf.bag.reader import iter_raw
    from biomech_ekf.nodes.calibration_node import CalibrationNode

    _patched_imu_rule(monkeypatch)
    raw_imu = next(raw for topic, _, _, raw in iter_raw(rigid_bag, ["/imu/body_imu"]))
    with rh.RosSession() as ros:
        fusion = ros.fusion_node(spin=False, model_file=RIGID, use_sim_time=True)
        assert {r.source for r in fusion.routes.values()} == {"markers", "table:/imu/body_imu"}
        rh.feed(fusion, "/imu/body_imu", b"\x00\x01\x00\x00garbage", 0.1)
        assert fusion.invalid_messages == {"table:/imu/body_imu": 1}  # counted under the table's key

        node = ros.add(CalibrationNode(parameter_overrides=rh.overrides({"model_file": RIGID}), context=ros.context))
        assert set(node.subscriptions_by_topic) == {"/markers", "/imu/body_imu"}
        node.start()
        rh.feed(node, "/imu/body_imu", b"\x00\x01\x00\x00garbage")
        rh.feed(node, "/markers", ts.serialize(ts.message_class(ts.MARKER_ARRAY)(markers=[])))
        assert node.invalid_messages == {"/imu/body_imu": 1} and node.empty_marker_frames == 1
        rh.feed(node, "/imu/body_imu", raw_imu)
        collected = node._collector._samples
        assert len(collected) == 1 and collected[0].source == "/imu/body_imu"
        assert node._collector._frames == []  # the empty array was not collected


def _same_sample(a: object, b: object) -> None:
    for name in vars(b):
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(y, np.ndarray) or isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y, name


def test_the_imu_route_reads_the_fast_view_and_gives_the_rosbags_sample() -> None:
    """Live IMU messages go through fast_cdr.imu_view; rclpy's bytes (trailing padding) included."""
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Imu

    from biomech_ekf.msgs import fast_cdr

    route = routes.route("/imu/a", ts.IMU)
    assert route.decode is fast_cdr.imu_view
    rng = np.random.default_rng(3)
    for frame_id in ("", "a", "a_link", "thigh_imu_12"):  # every alignment after the string
        msg = cv.imu_msg(3.000000011, frame_id, rng.normal(size=3), rng.normal(size=3), 0.02, (1.0, 2.0, 3.0))
        raw = ts.serialize(msg)
        from_rclpy = serialize_message(deserialize_message(raw, Imu))
        expected = cv.imu_sample_from_imu(ts.deserialize(raw, ts.IMU), source="/imu/a")
        for data in (raw, from_rclpy):
            _same_sample(route.measurement(data, 9.0), expected)


def test_the_bag_reader_and_the_replay_read_along_the_table(
    monkeypatch: pytest.MonkeyPatch, rigid_bag: Path, rigid_body_model
) -> None:
    """The reader converts and keys each topic by its route: a changed IMU rule changes what it
    reads, and the replay counts what it rejects under the rule's source key."""
    from biomech_ekf.bag.reader import BagReader
    from biomech_ekf.msgs import fast_cdr
    from biomech_ekf.pipeline import PipelineConfig, Variant
    from biomech_ekf.pipeline.replay import replay_bag

    rule = routes.RULES[ts.IMU]

    def convert(topic: str, zero: bool, plate: str) -> routes.Converter:
        inner = rule.convert(topic, zero, plate)

        def tagged(msg: object, arrival_s: float) -> object:
            sample = inner(msg, arrival_s)
            if sample.stamp_s > 1.0:
                raise ValueError("late IMU sample")  # rejected, counted under the table's key
            return sample

        return tagged

    monkeypatch.setitem(routes.RULES, ts.IMU, routes._Rule(rule.decode, convert, lambda topic, plate: f"table:{topic}"))
    with BagReader(rigid_bag) as bag:
        assert bag._measurement_decoder(next(c for c in bag.reader.connections if c.msgtype == ts.IMU)) is (
            fast_cdr.imu_view
        )
        got = list(bag.read_measurements("/markers", imu_topics=["/imu/body_imu"]))
        assert {topic: r.source for topic, r in bag.routes.items()} == {
            "/markers": "markers",
            "/imu/body_imu": "table:/imu/body_imu",
        }
        late = bag.rejected["/imu/body_imu"]
    imu_stamps = [m.stamp_s for _, m in got if hasattr(m, "angular_velocity_rad_s")]
    assert imu_stamps and max(imu_stamps) <= 1.0 and late > 100
    result = replay_bag(rigid_bag, rigid_body_model, PipelineConfig(variant=Variant.FULL))
    assert result.invalid_messages == {"table:/imu/body_imu": late}
