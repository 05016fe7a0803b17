"""The one route table: message type → (decode, convert, source key).

A :class:`Route` is one input topic: how its CDR bytes are decoded (the Jazzy type store, or the
field-skipping readers of :mod:`~biomech_ekf.msgs.fast_cdr` for MarkerArrays and Imus: the same
fields, 3× faster), converted to a measurement (:mod:`biomech_ekf.msgs.conversions`, with the
arrival time for an empty MarkerArray) and the source key the pipeline counts it under
(:meth:`Pipeline.source_of <biomech_ekf.pipeline.pipeline.Pipeline.source_of>` of the
measurement): ``markers`` for marker arrays, the topic for an IMU, ``wrench:<plate>`` for a force
plate. The fusion node and the calibration node build their subscriptions from :func:`route`, the
bag reader (:meth:`~biomech_ekf.bag.reader.BagReader.read_measurements`) its plan.

A route's decoder reads Jazzy's layout of the type (live messages, and bag topics recorded with
Jazzy's definition: same RIHS01 hash); the bag reader decodes other layouts with the bag's own
definition and converts them along the same route.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

from biomech_ekf.errors import ConfigError
from biomech_ekf.measurements import Measurement
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.msgs.fast_cdr import imu_view, marker_array_view

Converter = Callable[[Any, float], Measurement]  # (decoded message, arrival s) → measurement


@dataclass(frozen=True)
class Route:
    """One input: the topic, its message type, the pipeline source key, decoder and converter."""

    topic: str
    msgtype: str
    source: str
    decode: Callable[[bytes], Any]  # Jazzy CDR bytes → message (or a view with the fields convert reads)
    convert: Converter

    def measurement(self, raw: bytes, arrival_s: float) -> Measurement:
        """The measurement of one serialized message (MeasurementError and decoding errors raise)."""
        return self.convert(self.decode(raw), arrival_s)


@dataclass(frozen=True)
class _Rule:
    decode: Callable[[bytes], Any]
    convert: Callable[[str, bool, str], Converter]  # (topic, zero_is_occluded, plate) → converter
    source: Callable[[str, str], str]  # (topic, plate) → source key


def _generic(msgtype: str) -> Callable[[bytes], Any]:
    return partial(ts.deserialize, msgtype=msgtype)


def _marker_array(topic: str, zero: bool, plate: str) -> Converter:
    return lambda m, t: cv.marker_frame_from_marker_array(m, zero, arrival_s=t)


def _mocap4r2(topic: str, zero: bool, plate: str) -> Converter:
    return lambda m, t: cv.marker_frame_from_mocap4r2(m, zero)


def _imu(topic: str, zero: bool, plate: str) -> Converter:
    return lambda m, t: cv.imu_sample_from_imu(m, source=topic)


def _wrench(topic: str, zero: bool, plate: str) -> Converter:
    return lambda m, t: cv.wrench_sample_from_wrench_stamped(m, plate)


#: message type → how it is decoded, converted and counted.
RULES: dict[str, _Rule] = {
    ts.MARKER_ARRAY: _Rule(marker_array_view, _marker_array, lambda topic, plate: "markers"),
    ts.MOCAP4R2_MARKERS: _Rule(_generic(ts.MOCAP4R2_MARKERS), _mocap4r2, lambda topic, plate: "markers"),
    ts.IMU: _Rule(imu_view, _imu, lambda topic, plate: topic),
    ts.WRENCH_STAMPED: _Rule(_generic(ts.WRENCH_STAMPED), _wrench, lambda topic, plate: f"wrench:{plate}"),
}


def decoder(msgtype: str) -> Callable[[bytes], Any] | None:
    """The route decoder of ``msgtype`` (Jazzy layout), None for a type without a route."""
    rule = RULES.get(msgtype)
    return rule.decode if rule is not None else None


def route(topic: str, msgtype: str, *, zero_is_occluded: bool = False, plate: str = "") -> Route:
    """The route of ``topic`` (a resolved, absolute name) carrying ``msgtype``.

    ``zero_is_occluded``: markers at exactly (0, 0, 0) are occluded. ``plate``: the force plate
    of a WrenchStamped topic. ConfigError for a type without a route or a wrench without a plate.
    """
    rule = RULES.get(msgtype)
    if rule is None:
        raise ConfigError(f"{topic}: no input route for type {msgtype}; inputs are {', '.join(RULES)}.")
    if msgtype == ts.WRENCH_STAMPED and not plate:
        raise ConfigError(f"{topic}: a {msgtype} input needs the force plate it comes from.")
    return Route(topic, msgtype, rule.source(topic, plate), rule.decode, rule.convert(topic, zero_is_occluded, plate))
