"""The fusion node: through DDS, and driven through its own subscription callbacks.

Tests that need exact, repeatable timing feed the node's subscription callbacks directly with the
bag's CDR bytes, the node's ROS time set to each message's log time (``use_sim_time`` and no
``/clock``), which is what the offline replay uses as arrival time. Tests about transport (the
accuracy run, a burst, the services, /diagnostics) go through DDS in one process.
"""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import ros_harness as rh
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from biomech_ekf.bag.reader import iter_raw, read_topic
from biomech_ekf.errors import ConfigError
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.nodes.fusion_node import FusionNode, main
from biomech_ekf.nodes.player_node import BagPlayer
from biomech_ekf.pipeline.diagnostics import ERROR, OK, WARN
from biomech_ekf.pipeline.parameters import PARAMETERS, check_values, pipeline_config, read_parameter_file
from biomech_ekf.pipeline.pipeline import FilterState

ROOT = Path(__file__).resolve().parents[1]
RIGID = str(ROOT / "config" / "models" / "rigid_body" / "rigid_body.yaml")
IMU_TOPIC = "/imu/body_imu"
SENSOR_TOPICS = ["/markers", IMU_TOPIC]


@pytest.fixture(scope="module")
def raw_messages(rigid_bag: Path) -> list[tuple[str, str, int, bytes]]:
    return list(iter_raw(rigid_bag, SENSOR_TOPICS))


def direct_node(ros: rh.RosSession, **params: object) -> FusionNode:
    """A FusionNode that is not spun: the test calls its callbacks, at ROS times it sets."""
    node = ros.fusion_node(spin=False, model_file=RIGID, use_sim_time=True, **params)
    node.collected = []
    node.estimate_sink = node.collected.append
    return node


def feed_until(node: FusionNode, messages: list, end_s: float, start_s: float = -1.0, topics=None) -> None:
    for topic, _, log_ns, raw in messages:
        t = log_ns / 1e9
        if start_s <= t < end_s and (topics is None or topic in topics):
            rh.feed(node, topic, raw, t)


def restamp(raw: bytes, msgtype: str, stamp_s: float, frame_id: str | None = None) -> bytes:
    msg = ts.deserialize(raw, msgtype)
    stamp = cv.stamp_from_seconds(stamp_s)
    headers = [m.header for m in msg.markers] if msgtype == ts.MARKER_ARRAY else [msg.header]
    for header in headers:
        header.stamp = stamp
        if frame_id is not None:
            header.frame_id = frame_id
    return ts.serialize(msg)


def status(node: FusionNode, suffix: str) -> tuple[str, int, str, dict[str, str]]:
    for entry in node.diagnostic_statuses():
        if entry[0].endswith(suffix):
            return entry
    raise AssertionError(f"no diagnostic status {suffix!r} in {[e[0] for e in node.diagnostic_statuses()]}")


def default_values() -> dict:
    return check_values({p.name: p.default for p in PARAMETERS})


# --- parameters ---------------------------------------------------------------------------------


def test_fusion_yaml_documents_every_parameter_with_its_default() -> None:
    path = ROOT / "config" / "fusion.yaml"
    values = read_parameter_file(path)
    assert set(values) == {p.name for p in PARAMETERS}
    for spec in PARAMETERS:
        assert values[spec.name] == spec.default, spec.name
        assert type(values[spec.name]) is type(spec.default), spec.name
    lines = path.read_text(encoding="utf-8").splitlines()
    stack: list[tuple[int, str]] = []  # (indent, key) of the enclosing mappings
    commented = set()
    for i, line in enumerate(lines):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        indent = len(line) - len(line.lstrip())
        while stack and stack[-1][0] >= indent:
            stack.pop()
        key, _, value = text.partition(":")
        name = ".".join([k for _, k in stack[2:]] + [key])  # below fusion_node.ros__parameters
        if value.strip():
            if lines[i - 1].strip().startswith("#"):
                commented.add(name)
        else:
            stack.append((indent, key))
    assert commented == {p.name for p in PARAMETERS}


@pytest.mark.parametrize(
    ("name", "value", "reason"),
    [("variant", "bogus", "variant 'bogus' is unknown"), ("noise.marker_std_m", -1.0, "must be positive")],
)
def test_bad_parameter_refuses_to_start(ros: rh.RosSession, name: str, value: object, reason: str) -> None:
    with pytest.raises(ConfigError, match=reason):
        ros.fusion_node(spin=False, model_file=RIGID, **{name: value})


def test_main_exits_2_with_the_reason() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["fusion_node", "--ros-args", "-p", "variant:=bogus", "-p", f"model_file:={RIGID}"])
    assert exc.value.code == 2
    # the console script itself: one line, no traceback
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "biomech_ekf.nodes.fusion_node",
            "--ros-args",
            "-p",
            "noise.marker_std_m:=-1.0",
            "-p",
            f"model_file:={RIGID}",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "must be positive" in proc.stderr
    assert len([line for line in proc.stderr.splitlines() if "cannot start" in line]) == 1


def test_runtime_parameters(ros: rh.RosSession) -> None:
    node = direct_node(ros)
    result = node.set_parameters([Parameter("noise.marker_std_m", value=0.004)])[0]
    assert result.successful, result.reason
    assert node.pipeline.config.filter.marker_std_m == 0.004
    refused = node.set_parameters([Parameter("alignment.max_delay_s", value=0.2)])[0]
    assert not refused.successful and "restart" in refused.reason
    bad = node.set_parameters([Parameter("noise.marker_std_m", value=-1.0)])[0]
    assert not bad.successful and "positive" in bad.reason
    assert node.pipeline.config.filter.marker_std_m == 0.004


# --- live (callbacks) vs offline ----------------------------------------------------------------


def test_live_equals_offline_replay(ros: rh.RosSession, rigid_bag: Path, rigid_body_model, raw_messages) -> None:
    node = direct_node(ros)
    feed_until(node, raw_messages, end_s=1e9)
    live = node.collected + node.pipeline.flush()
    from biomech_ekf.pipeline.replay import replay_bag

    offline = replay_bag(rigid_bag, rigid_body_model, pipeline_config(default_values())).estimates
    assert len(live) == len(offline) == 400
    for a, b in zip(live, offline, strict=True):
        assert a.stamp_s == b.stamp_s
        for field in ("position", "velocity", "acceleration", "effort", "position_std"):
            np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=0, atol=1e-9, err_msg=field)
    stats = node.pipeline.stats
    assert stats.sources["markers"].processed == 400 and stats.sources[IMU_TOPIC].processed == 800
    assert node.pipeline.state is FilterState.RUNNING


def test_out_of_order_and_late_messages(ros: rh.RosSession, raw_messages) -> None:
    node = direct_node(ros)
    feed_until(node, raw_messages, end_s=1.0)
    markers = [(log_ns / 1e9, raw) for topic, _, log_ns, raw in raw_messages if topic == "/markers"]
    imus = [(log_ns / 1e9, raw) for topic, _, log_ns, raw in raw_messages if topic == IMU_TOPIC]
    before = len(node.collected)
    # two frames swapped, both ahead of the IMU: buffered, then processed in stamp order
    (t1, f1), (t2, f2) = [(t, r) for t, r in markers if 1.0 <= t < 1.025][:2]
    rh.feed(node, "/markers", f2, 1.0)
    rh.feed(node, "/markers", f1, 1.001)
    for t, raw in imus:
        if 1.0 <= t < 1.03:
            rh.feed(node, IMU_TOPIC, raw, 1.002)
    stamps = [e.stamp_s for e in node.collected[before:]]
    assert stamps[:2] == [t1, t2]
    assert node.pipeline.stats.sources["markers"].late == 0
    # a frame older than what was released: late, counted, not processed
    processed = node.pipeline.stats.sources["markers"].processed
    old = next(r for t, r in markers if t >= 0.5)
    rh.feed(node, "/markers", old, 1.01)
    assert node.pipeline.stats.sources["markers"].late == 1
    assert node.pipeline.stats.sources["markers"].processed == processed
    assert all(e.stamp_s != 0.5 for e in node.collected[before + 2 :])
    assert status(node, "source markers")[3]["late"] == "1"


def test_silent_imu_is_reported_and_its_return(ros: rh.RosSession, raw_messages) -> None:
    node = direct_node(ros)
    feed_until(node, raw_messages, end_s=1.0)
    assert status(node, f"source {IMU_TOPIC}")[1] == OK
    count = len(node.collected)
    feed_until(node, raw_messages, start_s=1.0, end_s=2.0, topics=["/markers"])  # the IMU goes quiet
    source = status(node, f"source {IMU_TOPIC}")
    assert source[1] == WARN and "silent" in source[2]
    filt = status(node, "filter")
    assert filt[1] >= WARN and IMU_TOPIC in filt[3]["silent_sources"]
    assert len(node.collected) - count >= 95  # markers still processed without the IMU
    feed_until(node, raw_messages, start_s=2.0, end_s=2.5)  # it is back
    assert status(node, f"source {IMU_TOPIC}")[1] == OK
    assert status(node, "filter")[3]["silent_sources"] == ""
    assert node.pipeline.stats.sources[IMU_TOPIC].late == 0


def test_clock_jump_resets_and_says_so(ros: rh.RosSession, raw_messages) -> None:
    """The header stamps jump back (the mocap system restarted its clock); arrival goes on."""
    node = direct_node(ros)
    feed_until(node, raw_messages, end_s=2.0)
    resets = node.pipeline.stats.resets
    for topic, _, log_ns, raw in raw_messages:
        t = log_ns / 1e9
        if t < 1.0:
            rh.feed(node, topic, raw, 2.0 + t)
    stats = node.pipeline.stats
    assert stats.clock_jumps == 1 and stats.resets == resets + 1
    assert sum("jumped backwards" in w for w in node.logged_warnings) == 1
    filt = status(node, "filter")
    assert filt[1] >= WARN and "jumped backwards" in filt[2] and filt[3]["clock_jumps"] == "1"
    assert node.collected[-1].stamp_s < 1.0  # re-initialised on the new clock
    assert node.pipeline.state is FilterState.RUNNING


def test_looped_bag_clock_jump(ros: rh.RosSession, raw_messages) -> None:
    """Stamps and arrival (ROS time under use_sim_time) jump back together: one jump, one reset."""
    node = direct_node(ros)
    feed_until(node, raw_messages, end_s=2.0)
    feed_until(node, raw_messages, end_s=1.0)  # arrival (ROS time) jumps back too
    assert node.pipeline.stats.clock_jumps == 1
    assert node.collected[-1].stamp_s > 0.9
    assert sum("jumped backwards" in w for w in node.logged_warnings) == 1


def test_unknown_imu_frame_id_counted_and_warned_once(ros: rh.RosSession, raw_messages) -> None:
    node = direct_node(ros)
    feed_until(node, raw_messages, end_s=0.5)
    ghost = next(raw for topic, _, _, raw in raw_messages if topic == IMU_TOPIC)
    for k in range(10):
        rh.feed(node, IMU_TOPIC, restamp(ghost, ts.IMU, 0.5 + 0.0025 + 0.005 * k, frame_id="ghost"), 0.5 + 0.005 * k)
    feed_until(node, raw_messages, start_s=0.5, end_s=1.0)
    assert node.pipeline.stats.unknown_imus["ghost"] == 10
    assert sum("ghost" in w for w in node.logged_warnings) == 1
    filt = status(node, "filter")
    assert filt[1] >= WARN and "ghost" in filt[2] and filt[3]["unknown_imus"] == "10"
    assert node.pipeline.stats.sources[IMU_TOPIC].processed >= 190  # the real IMU still used


def test_bad_messages_are_counted_not_fatal(ros: rh.RosSession, raw_messages) -> None:
    node = direct_node(ros)
    feed_until(node, raw_messages, end_s=0.5)
    rh.feed(node, IMU_TOPIC, b"\x00\x01\x00\x00garbage", 0.5)
    imu = ts.deserialize(next(raw for topic, _, _, raw in raw_messages if topic == IMU_TOPIC), ts.IMU)
    imu = dataclasses.replace(imu, angular_velocity=dataclasses.replace(imu.angular_velocity, x=float("nan")))
    rh.feed(node, IMU_TOPIC, ts.serialize(imu), 0.5)
    duplicate = cv.marker_array_msg(0.5, ["RB1", "RB1"], np.zeros((2, 3)) + 0.1, "world")  # (an empty one is valid)
    rh.feed(node, "/markers", ts.serialize(duplicate), 0.5)
    assert node.invalid_messages == {IMU_TOPIC: 2, "markers": 1}
    assert status(node, f"source {IMU_TOPIC}")[3]["invalid"] == "2"
    count = len(node.collected)
    feed_until(node, raw_messages, start_s=0.5, end_s=1.0)
    assert len(node.collected) - count >= 45


# --- through DDS --------------------------------------------------------------------------------


def test_end_to_end_accuracy_and_diagnostics(ros: rh.RosSession, rigid_bag: Path) -> None:
    node = ros.fusion_node(model_file=RIGID, qos_depth=200)
    probe = ros.node("probe")
    joint_states = rh.Collector(probe, "/joint_states", ts.JOINT_STATE)
    full = rh.Collector(probe, "/joint_state_full", ts.JOINT_TRAJECTORY)
    markers = rh.Collector(probe, "/estimated_markers", ts.MARKER_ARRAY)
    diagnostics = rh.Collector(probe, "/diagnostics", ts.DIAGNOSTIC_ARRAY)
    ros.start()
    player = ros.add(BagPlayer(rigid_bag, SENSOR_TOPICS, context=ros.context), spin=False)
    assert rh.wait_for_subscribers(player.publishers_by_topic.values())
    assert rh.wait_until(lambda: node._pub_full.get_subscription_count() and node._pub_markers.get_subscription_count())
    sent = player.play(rate=2.0)
    assert sent == 1200
    rh.wait_until(lambda: len(joint_states.items) >= 400, timeout_s=5.0)
    assert diagnostics.wait_for(1, timeout_s=3.0)
    received = joint_states.messages
    assert len(received) >= 390  # best effort on localhost: (almost) nothing lost
    assert len(full.messages) >= 390 and markers.messages
    truth = read_topic(rigid_bag, "/truth/joint_states")
    truth_t = np.array([t for t, _ in truth])
    truth_z = np.array([np.asarray(m.position) for _, m in truth])
    times = np.array([cv.seconds_from_stamp(m.header.stamp) for m in received])
    position = np.array([np.asarray(m.position) for m in received])
    assert list(received[0].name) == list(node.pipeline.model.coordinate_names)
    at_frames = rh.at_truth_stamps(times, truth_t)
    assert at_frames.sum() >= 380, (at_frames.sum(), node.pipeline.stats.rate_estimates)
    times, position = times[at_frames], position[at_frames]
    late = times >= 2.0  # after the IK twin of the rigid body at start has been corrected
    kinds = node.pipeline.model.coordinate_kinds
    angles = [i for i, k in enumerate(kinds) if k != "prismatic"]
    rms = rh.angle_rms_deg(times[late], position[late], truth_t, truth_z, angles)
    assert np.all(rms < 1.0), rms
    translation = [i for i, k in enumerate(kinds) if k == "prismatic"]
    index = np.searchsorted(truth_t, times[late] - 1e-9)
    assert np.sqrt(np.mean((position[late][:, translation] - truth_z[index][:, translation]) ** 2)) < 0.005
    # the diagnostics message: a status per source and the filter status
    msg = diagnostics.messages[-1]
    by_name = {s.name: s for s in msg.status}
    assert {"fusion_node: source markers", f"fusion_node: source {IMU_TOPIC}", "fusion_node: filter"} <= set(by_name)
    source = {kv.key: kv.value for kv in by_name["fusion_node: source markers"].values}
    assert {"rate_hz", "received", "late", "rejected", "gated"} <= set(source)
    assert float(source["rate_hz"]) > 50.0 and int(source["received"]) > 50
    filt = {kv.key: kv.value for kv in by_name["fusion_node: filter"].values}
    for key in (
        "state",
        "status_message",
        "visible_markers",
        "marker_nis_mean",
        "imu_nis_mean",
        "step_time_ms",
        "unknown_labels",
        "unknown_imus",
        "clock_jumps",
        "resets",
    ):
        assert key in filt, key
    assert by_name["fusion_node: filter"].level in (OK, WARN, ERROR)


def test_burst_of_marker_frames(ros: rh.RosSession, raw_messages) -> None:
    node = ros.fusion_node(model_file=RIGID, variant="markers", qos_depth=200)
    probe = ros.node("burst")
    joint_states = rh.Collector(probe, "/joint_states", ts.JOINT_STATE)
    publisher = probe.create_publisher(rh.rclpy_message_class(ts.MARKER_ARRAY), "/markers", rh.reliable_qos(200))
    ros.start()
    assert rh.wait_for_subscribers([publisher, node._pub_joint_states])
    frames = [raw for topic, _, _, raw in raw_messages if topic == "/markers"][:60]
    for raw in frames:  # back to back, no pause
        publisher.publish(raw)
    assert joint_states.wait_for(60, timeout_s=10.0), len(joint_states.items)
    stamps = [cv.seconds_from_stamp(m.header.stamp) for m in joint_states.messages]
    assert stamps == sorted(stamps) and len(set(stamps)) == 60
    assert node.pipeline.stats.sources["markers"].late == 0


def test_reset_and_load_calibration_services(ros: rh.RosSession, raw_messages) -> None:
    node = ros.fusion_node(model_file=RIGID)
    probe = ros.node("client")
    reset = probe.create_client(Trigger, "/fusion_node/reset")
    load = probe.create_client(Trigger, "/fusion_node/load_calibration")
    ros.start()
    with node._lock:
        feed_until(node, raw_messages, end_s=0.5)
    assert node.pipeline.state is FilterState.RUNNING
    resets = node.pipeline.stats.resets
    assert reset.wait_for_service(timeout_sec=5.0)
    future = reset.call_async(Trigger.Request())
    assert rh.wait_until(future.done, timeout_s=5.0)
    assert future.result().success
    assert node.pipeline.stats.resets == resets + 1 and node.pipeline.state is FilterState.WAITING
    assert load.wait_for_service(timeout_sec=5.0)
    future = load.call_async(Trigger.Request())
    assert rh.wait_until(future.done, timeout_s=5.0)
    assert not future.result().success and "empty" in future.result().message


def test_publish_rate_timer(ros: rh.RosSession, raw_messages) -> None:
    # output.rate_hz 0: no estimate predicted through the silence after the feed, the latest stays
    node = ros.fusion_node(model_file=RIGID, publish_rate_hz=20.0, **{"output.rate_hz": 0.0})
    probe = ros.node("rate")
    joint_states = rh.Collector(probe, "/joint_states", ts.JOINT_STATE)
    ros.start()
    assert rh.wait_for_subscribers([node._pub_joint_states])
    with node._lock:
        feed_until(node, raw_messages, end_s=0.5)  # 50 marker frames at once
    assert node.latest_estimate is not None
    time.sleep(0.2)
    before = len(joint_states.items)
    time.sleep(0.5)
    ticks = len(joint_states.items) - before
    assert 4 <= ticks <= 16, ticks  # the 20 Hz timer, not one per frame
    last = joint_states.messages[-1]
    assert cv.seconds_from_stamp(last.header.stamp) == node.latest_estimate.stamp_s


def test_events_executor_as_main_spins_it(rigid_bag: Path) -> None:
    """main()'s executor (rclpy's EventsExecutor in timed slices): raw inputs, timers, services."""
    with rh.RosSession(executor="events") as ros:
        node = ros.fusion_node(model_file=RIGID, qos_depth=200)
        probe = ros.node("events_probe")
        joint_states = rh.Collector(probe, "/joint_states", ts.JOINT_STATE)
        diagnostics = rh.Collector(probe, "/diagnostics", ts.DIAGNOSTIC_ARRAY)
        reset = probe.create_client(Trigger, "/fusion_node/reset")
        ros.start()
        player = ros.add(BagPlayer(rigid_bag, SENSOR_TOPICS, context=ros.context), spin=False)
        assert rh.wait_for_subscribers([*player.publishers_by_topic.values(), node._pub_joint_states])
        assert player.play(rate=1.0) == 1200  # real time: a loaded machine still keeps up
        assert rh.wait_until(lambda: len(joint_states.items) >= 390, timeout_s=5.0), len(joint_states.items)
        assert diagnostics.wait_for(1, timeout_s=3.0)  # the 1 Hz timer
        assert node.pipeline.stats.sources["markers"].received >= 390
        assert reset.wait_for_service(timeout_sec=5.0)
        future = reset.call_async(Trigger.Request())
        assert rh.wait_until(future.done, timeout_s=5.0) and future.result().success
        stamps = [cv.seconds_from_stamp(m.header.stamp) for m in joint_states.messages]
        assert stamps == sorted(stamps)


def test_a_silent_marker_source_the_poll_timer_keeps_the_markers_only_output(ros: rh.RosSession, raw_messages) -> None:
    """Markers only, the marker source silent from 2 s: the node's poll timer (called here at the ROS
    times it would fire) publishes predicted estimates every output period, counted on /diagnostics."""
    node = direct_node(ros, variant="markers")
    feed_until(node, raw_messages, end_s=2.0, topics={"/markers"})
    last_frame_s = node.collected[-1].stamp_s
    before = len(node.collected)
    for k in range(1, 51):  # 1 s of the 50 Hz poll timer
        rh.set_ros_time(node, 2.0 + 0.02 * k)
        node._on_poll()
    stamps = np.array([e.stamp_s for e in node.collected[before:]])
    assert stamps.size == node.pipeline.stats.silence_estimates >= 80  # ~100 Hz for ~0.9 s (max_delay_s 0.1)
    np.testing.assert_allclose(np.diff(np.concatenate([[last_frame_s], stamps])), 0.01, atol=1e-6)
    assert status(node, "filter")[3]["silence_estimates"] == str(stamps.size)


def test_an_empty_marker_array_is_an_occluded_frame_at_the_node_clock(ros: rh.RosSession, raw_messages) -> None:
    """Total marker loss: the bridge sends empty MarkerArrays; estimates go on at their arrival."""
    node = direct_node(ros)
    nothing = ts.serialize(ts.message_class(ts.MARKER_ARRAY)(markers=[]))
    lost = []
    for topic, _, log_ns, raw in raw_messages:
        t = log_ns / 1e9
        if t >= 2.5:
            break
        if topic == "/markers" and t >= 2.0:
            rh.feed(node, topic, nothing, t + 0.002)  # stamped at arrival: 2 ms after the capture
            lost.append(t + 0.002)
        else:
            rh.feed(node, topic, raw, t)
    flushed = node.pipeline.flush()  # the last frame waits for the IMU past it (imu_after_frame_s)
    stamps = np.array([e.stamp_s for e in [*node.collected, *flushed]])
    np.testing.assert_allclose(stamps[stamps >= 2.0], lost, atol=1e-9)
    stats = node.pipeline.stats
    assert stats.arrival_stamped_frames == len(lost) == 50 and stats.rate_estimates == 0
    assert node.invalid_messages.get("markers", 0) == 0
    filt = status(node, "filter")[3]
    assert filt["empty_marker_frames_stamped_at_arrival"] == "50"
    assert filt["rate_estimates"] == "0"
    assert filt["gated_imu_samples"] == f"body_imu={stats.sources[IMU_TOPIC].gated}"
    assert int(filt["imu_samples_message_covariance"]) > 0 and filt["imu_samples_configured_std"] == "0"
    imu = status(node, f"source {IMU_TOPIC}")[3]
    assert imu["imu"] == "body_imu" and imu["gated"] == str(stats.sources[IMU_TOPIC].gated)
    # the simulator's message covariance is below the configured stds: raised to them on every sample
    assert imu["raised_to_floor"] == imu["message_covariance"]
    assert int(imu["message_covariance"]) == int(filt["imu_samples_message_covariance"])


def test_fixed_lag_and_std_topic(ros: rh.RosSession, rigid_bag: Path) -> None:
    """smoothing.lag_s: estimates come lag_s late with their own stamps, smoothed; joint_state_std
    carries the std of q, q̇ and τ of each (finite, positive)."""
    node = ros.fusion_node(model_file=RIGID, qos_depth=200, **{"smoothing.lag_s": 0.05})
    probe = ros.node("probe")
    joint_states = rh.Collector(probe, "/joint_states", ts.JOINT_STATE)
    std = rh.Collector(probe, "/joint_state_std", ts.JOINT_STATE)
    ros.start()
    player = ros.add(BagPlayer(rigid_bag, SENSOR_TOPICS, context=ros.context), spin=False)
    assert rh.wait_for_subscribers(player.publishers_by_topic.values())
    assert rh.wait_until(lambda: node._pub_std.get_subscription_count())
    player.play(rate=2.0)
    rh.wait_until(lambda: len(std.items) >= 380, timeout_s=5.0)
    assert node.pipeline.smoother is not None and node.pipeline.smoother.released >= 380
    received = std.messages
    assert len(received) >= 380
    n = node.pipeline.model.n
    for msg in received[50::50]:
        assert list(msg.name) == list(node.pipeline.model.coordinate_names)
        for values in (msg.position, msg.velocity, msg.effort):
            values = np.asarray(values)
            assert values.shape == (n,) and np.all(np.isfinite(values)) and np.all(values > 0.0)
    truth = read_topic(rigid_bag, "/truth/joint_states")
    truth_t = np.array([t for t, _ in truth])
    truth_z = np.array([np.asarray(m.position) for _, m in truth])
    states = joint_states.messages
    times = np.array([cv.seconds_from_stamp(m.header.stamp) for m in states])
    position = np.array([np.asarray(m.position) for m in states])
    at_frames = rh.at_truth_stamps(times, truth_t)
    assert at_frames.sum() >= 370, (at_frames.sum(), node.pipeline.stats.rate_estimates)
    times, position = times[at_frames], position[at_frames]
    late = times >= 2.0
    angles = [i for i, k in enumerate(node.pipeline.model.coordinate_kinds) if k != "prismatic"]
    assert np.all(rh.angle_rms_deg(times[late], position[late], truth_t, truth_z, angles) < 1.0)


# --- one calibration rule: node start, ~/load_calibration and replay -----------------------------


def _marker_placing_calibration(model, path: Path, shift_m: float = 0.004) -> Path:
    """A calibration of the rigid body that moves the IMU and places marker RB1 ``shift_m`` off
    its nominal position (computed for another model name: one warning to show)."""
    from biomech_ekf.calibration.calibration_file import (
        Calibration,
        ImuCalibration,
        MarkerPlacement,
        save_calibration,
    )

    spec = model.imus[0]
    marker = model.markers[model.marker_index["RB1"]]
    calibration = Calibration(
        model_name="rigid_body_elsewhere",
        imus=[
            ImuCalibration(
                spec.name,
                spec.segment,
                np.asarray(spec.position_m) + 0.002,
                np.asarray(spec.orientation_xyzw),
                np.array([0.002, -0.001, 0.0]),
                "static-cluster",
            )
        ],
        markers={"RB1": MarkerPlacement("RB1", marker.segment, np.asarray(marker.position_m) + shift_m)},
    )
    return save_calibration(calibration, path)


def test_replay_equals_the_live_node_for_a_calibration_that_places_markers(
    ros: rh.RosSession, rigid_bag: Path, rigid_body_model, raw_messages, tmp_path: Path, capsys
) -> None:
    from biomech_ekf.bag.estimates import JOINT_STATE_FULL
    from biomech_ekf.cli.main import main as cli_main
    from biomech_ekf.cli.replay import series_from_trajectory_topic

    calibration = _marker_placing_calibration(rigid_body_model, tmp_path / "calibration.yaml")
    node = direct_node(ros, calibration_file=str(calibration))
    rb1 = node.pipeline.model.markers[node.pipeline.model.marker_index["RB1"]].position_m
    nominal = rigid_body_model.markers[rigid_body_model.marker_index["RB1"]].position_m
    np.testing.assert_allclose(rb1, np.asarray(nominal) + 0.004)  # the node placed the marker
    assert sum("rigid_body_elsewhere" in w for w in node.logged_warnings) == 1
    feed_until(node, raw_messages, end_s=1e9)
    live = node.collected + node.pipeline.flush()

    out = tmp_path / "replayed"
    args = ["replay", str(rigid_bag), "--out", str(out), "--model", RIGID, "--calibration", str(calibration)]
    assert cli_main([*args, "--quiet"]) == 0
    offline = series_from_trajectory_topic(out, JOINT_STATE_FULL)
    assert len(live) == len(offline.times_s) == 400
    np.testing.assert_array_equal([e.stamp_s for e in live], offline.times_s)
    np.testing.assert_allclose([e.position for e in live], offline.position, rtol=0, atol=1e-9)
    np.testing.assert_allclose([e.velocity for e in live], offline.velocity, rtol=0, atol=1e-9)
    np.testing.assert_allclose([e.effort for e in live], offline.effort, rtol=0, atol=1e-6)
    warnings = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning: ")]
    assert sum("rigid_body_elsewhere" in w for w in warnings) == 1  # replay shows the calibration's warnings


def test_load_calibration_service_places_markers_too(ros: rh.RosSession, rigid_body_model, tmp_path: Path) -> None:
    """~/load_calibration re-reads calibration_file and applies it as the start does, markers included."""
    path = _marker_placing_calibration(rigid_body_model, tmp_path / "calibration.yaml", shift_m=0.0)
    node = direct_node(ros, calibration_file=str(path))
    _marker_placing_calibration(rigid_body_model, path, shift_m=0.006)  # recalibrated on disk
    response = node._on_load_calibration(Trigger.Request(), Trigger.Response())
    assert response.success, response.message
    model = node.pipeline.model
    nominal = rigid_body_model.markers[rigid_body_model.marker_index["RB1"]].position_m
    np.testing.assert_allclose(model.markers[model.marker_index["RB1"]].position_m, np.asarray(nominal) + 0.006)
    np.testing.assert_allclose(node.pipeline.gyro_bias[0], [0.002, -0.001, 0.0])
    assert "1 markers placed" in response.message


def test_an_imu_configured_by_topic_is_matched_by_topic(ros: rh.RosSession, raw_messages, tmp_path: Path) -> None:
    """``topic: imu/custom`` (relative, as a model file writes it): the node subscribes to
    /imu/custom and its samples, whatever their frame_id, are that IMU's."""
    model_dir = Path(RIGID).parent
    text = (model_dir / "rigid_body.yaml").read_text(encoding="utf-8")
    text = text.replace("urdf: rigid_body.urdf", f"urdf: {model_dir / 'rigid_body.urdf'}")
    text = text.replace("    frame_id: body_imu\n", "    frame_id: body_imu\n    topic: imu/custom\n")
    model_file = tmp_path / "rigid_custom_topic.yaml"
    model_file.write_text(text, encoding="utf-8")
    node = ros.fusion_node(spin=False, model_file=str(model_file), use_sim_time=True)
    assert "/imu/custom" in node.subscriptions_by_topic
    for topic, _, log_ns, raw in raw_messages:
        t = log_ns / 1e9
        if t >= 1.0:
            break
        if topic == IMU_TOPIC:  # on the configured topic, with a frame_id the model does not know
            rh.feed(node, "/imu/custom", restamp(raw, ts.IMU, t, frame_id="imu_link"), t)
        else:
            rh.feed(node, topic, raw, t)
    stats = node.pipeline.stats
    assert dict(stats.unknown_imus) == {}
    assert stats.sources["/imu/custom"].imu == "body_imu" and stats.sources["/imu/custom"].processed >= 190


# --- /diagnostics and the replay summary: the same counters --------------------------------------


def _summary_statuses(printed: str, prefix: str = "replay: ") -> dict[str, dict[str, str]]:
    """{status name without prefix: {key: value}} of the diagnostics part of a replay summary."""
    lines = printed.splitlines()
    found = {}
    for head, body in itertools.pairwise(lines):
        if head.startswith(prefix) and body.startswith("  "):
            name = head[len(prefix) :].split(" [", 1)[0]
            found[name] = dict(item.partition("=")[::2] for item in body.strip().split("; "))
    return found


def test_the_replay_summary_shows_every_counter_of_the_diagnostics(
    ros: rh.RosSession, rigid_bag: Path, raw_messages, tmp_path: Path, capsys
) -> None:
    node = direct_node(ros)
    feed_until(node, raw_messages, end_s=1e9)
    node.pipeline.flush()
    live = {name.removeprefix("fusion_node: "): values for name, _, _, values in node.diagnostic_statuses()}
    from biomech_ekf.cli.main import main as cli_main

    assert cli_main(["replay", str(rigid_bag), "--out", str(tmp_path / "out"), "--model", RIGID, "--quiet"]) == 0
    summary = _summary_statuses(capsys.readouterr().out)
    assert set(summary) == set(live) == {"source markers", f"source {IMU_TOPIC}", "filter"}
    for name, values in live.items():
        assert set(values) <= set(summary[name]), (name, set(values) - set(summary[name]))
        for key, value in values.items():  # the same data, the same counts
            if key not in ("rate_hz", "step_time_ms", "invalid", "invalid_messages"):
                assert summary[name][key] == value, (name, key)


def test_executor_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    from rclpy.executors import SingleThreadedExecutor

    from biomech_ekf.nodes.executor import EXECUTOR_ENV, make_executor

    with rh.RosSession() as ros:
        monkeypatch.setenv(EXECUTOR_ENV, "single")
        assert isinstance(make_executor(ros.context), SingleThreadedExecutor)
        monkeypatch.setenv(EXECUTOR_ENV, "threads")
        with pytest.raises(ConfigError, match="use 'events' or 'single'"):
            make_executor(ros.context)


# --- play --wait-subscribers --------------------------------------------------------------------


def test_player_waits_for_the_subscribers_and_none_of_the_start_is_lost(ros: rh.RosSession, rigid_bag: Path) -> None:
    from biomech_ekf.nodes.player_node import SubscriberTimeoutError

    player = ros.add(BagPlayer(rigid_bag, ["/markers"], context=ros.context), spin=False)
    started = time.monotonic()
    with pytest.raises(SubscriberTimeoutError, match=r"0 subscription.* on /markers after 0.2 s"):
        player.wait_for_subscribers(1, timeout_s=0.2)
    assert time.monotonic() - started < 2.0
    probe = ros.node("late_subscriber")
    ros.start()

    def subscribe_late() -> None:
        time.sleep(0.3)
        frames.append(rh.Collector(probe, "/markers", ts.MARKER_ARRAY))

    frames: list[rh.Collector] = []
    late = threading.Thread(target=subscribe_late)
    late.start()
    assert player.wait_for_subscribers(1, timeout_s=10.0) == 1
    late.join()
    assert player.play(rate=4.0) == 400
    collector = frames[0]
    collector.wait_for(400, timeout_s=5.0)
    assert len(collector.items) >= 390  # reliable on localhost: (almost) nothing lost under load ...
    first = cv.seconds_from_stamp(collector.messages[0].markers[0].header.stamp)
    bag_first = ts.deserialize(next(iter_raw(rigid_bag, ["/markers"]))[3], ts.MARKER_ARRAY)
    assert first == cv.seconds_from_stamp(bag_first.markers[0].header.stamp)  # ... and never the start


def test_play_without_subscribers_exits_2_with_the_reason(rigid_bag: Path, capsys) -> None:
    from biomech_ekf.cli.main import main as cli_main

    code = cli_main(["play", str(rigid_bag), "--wait-subscribers", "2", "--wait-timeout", "0.2"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--wait-subscribers 2: 0 subscription(s) on /markers after 0.2 s" in err[0]
