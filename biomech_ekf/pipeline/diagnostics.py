"""What the fusion node publishes on ``/diagnostics`` and ``biomech-ekf replay`` prints: one list
of statuses built from a :class:`~biomech_ekf.pipeline.pipeline.Pipeline` (no ROS here).

One status per input source (``<prefix>: source <key>``) and one for the filter
(``<prefix>: filter``), each ``(name, level, message, {key: value})`` as
``diagnostic_msgs/DiagnosticStatus`` holds it. The values are generic over the pipeline's
counters, so a counter added there shows up in both places without an edit here: every field of
:class:`~biomech_ekf.pipeline.pipeline.SourceCounters` per source; every entry of
:meth:`PipelineStats.robustness() <biomech_ekf.pipeline.pipeline.PipelineStats.robustness>` and
every rejection reason (``rejected_<reason>``) for the filter.

What the pipeline does not see is passed in by the caller (:class:`InputCounters`): the rate
per source, messages that could not be decoded or converted (``invalid``), pipeline exceptions.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

from biomech_ekf.pipeline.pipeline import FilterState, Pipeline, PipelineStats, SourceCounters

OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}
NOT_COUNTED = "not counted"  # the value of a counter the caller did not count


class DiagnosticEntry(NamedTuple):
    """One ``diagnostic_msgs/DiagnosticStatus``: name, level (0..3), message, key → value."""

    name: str
    level: int
    message: str
    values: dict[str, str]


@dataclass
class InputCounters:
    """What the node (or the replay) counts before a measurement reaches the pipeline."""

    expected_sources: Sequence[str] = ()  # source keys subscribed to: shown even before a message
    rates_hz: Mapping[str, float] = field(default_factory=dict)  # per source; missing = 0
    # Undecodable / unconvertible messages per source; None: the caller has not counted them
    # (shown as "not counted", never as 0).
    invalid_messages: Mapping[str, int] | None = field(default_factory=dict)
    internal_errors: int = 0  # exceptions of the pipeline itself (a bug: logged with the reason)
    reported_clock_jumps: int = 0  # clock jumps already reported (the note shows new ones only)


def record_invalid(stats: PipelineStats, invalid_messages: dict[str, int], source: str) -> int:
    """Count one message of ``source`` that could not be decoded or converted (the node's rule,
    used by the replay too): received, rejected, reason "invalid message"; returns the count."""
    counters = stats.sources[source]
    counters.received += 1
    counters.rejected += 1
    stats.rejections["invalid message"] += 1
    invalid_messages[source] = invalid_messages.get(source, 0) + 1
    return invalid_messages[source]


def key_of(text: str) -> str:
    """A diagnostic key of a reason: lower case, words joined by ``_``."""
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")


def _value(value: object) -> str | None:
    """The text of a counter field; None for an empty text or set (not shown)."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.6f}" if math.isfinite(value) else "nan"
    if isinstance(value, (set, frozenset, list, tuple)):
        return ",".join(sorted(str(v) for v in value)) or None
    text = str(value)
    return text or None


def source_values(counters: SourceCounters | None, rate_hz: float, invalid: int | None) -> dict[str, str]:
    """The key/values of one source: its rate, every SourceCounters field (an empty text or set
    left out), its invalid messages."""
    counters = counters or SourceCounters()
    values = {"rate_hz": f"{rate_hz:.1f}"}
    for spec in dataclasses.fields(SourceCounters):
        text = _value(getattr(counters, spec.name))
        if text is not None:
            values[spec.name] = text
    values["invalid"] = NOT_COUNTED if invalid is None else str(invalid)
    return values


def statuses(
    pipeline: Pipeline,
    now_s: float | None = None,
    inputs: InputCounters | None = None,
    prefix: str = "fusion_node",
) -> list[DiagnosticEntry]:
    """Every source's status and the filter's, at arrival time ``now_s`` (None: the latest
    arrival the pipeline saw, i.e. the end of a replay)."""
    inputs = inputs or InputCounters()
    stats = pipeline.stats
    aligner = pipeline.aligner
    now = aligner.now_s if now_s is None else now_s
    timeout = pipeline.config.alignment.sensor_timeout_s
    silent = set(aligner.silent_sources(now))
    expected = list(inputs.expected_sources)
    entries: list[DiagnosticEntry] = []
    for name in dict.fromkeys([*expected, *sorted(stats.sources)]):
        counters = stats.sources.get(name)
        if name not in expected and (counters is None or counters.received == 0):
            continue  # a key the pipeline counted under without a message on it
        state = aligner.sources.get(name)
        level, message = OK, "ok"
        if counters is None or counters.received == 0:
            level, message = WARN, "no message received yet"
        elif state is not None and state.disagrees:
            offset = stats.clock_disagreeing_sources.get(name, math.nan)
            level, message = WARN, f"clock disagrees with the other sources' by {offset:+.3f} s: messages rejected"
        elif name in silent and state is not None:
            level, message = WARN, f"silent for {now - state.last_arrival_s:.1f} s (sensor_timeout_s {timeout:g} s)"
        elif counters.rejected and counters.rejected >= counters.processed:
            level, message = WARN, f"{counters.rejected} of {counters.received} messages rejected"
        invalid = None if inputs.invalid_messages is None else inputs.invalid_messages.get(name, 0)
        values = source_values(counters, inputs.rates_hz.get(name, 0.0), invalid)
        entries.append(DiagnosticEntry(f"{prefix}: source {name}", level, message, values))
    entries.append(_filter_status(pipeline, silent, inputs, prefix))
    return entries


def _filter_status(pipeline: Pipeline, silent: set[str], inputs: InputCounters, prefix: str) -> DiagnosticEntry:
    stats = pipeline.stats
    level = {FilterState.RUNNING: OK, FilterState.WAITING: WARN, FilterState.DIVERGED: ERROR}[pipeline.state]
    notes: list[str] = []
    if silent:
        notes.append(f"silent sources: {', '.join(sorted(silent))}")
    if stats.unknown_imus:
        notes.append(f"unknown IMU frame_ids: {', '.join(sorted(stats.unknown_imus))}")
    if stats.unknown_labels:
        notes.append(f"{len(stats.unknown_labels)} unknown marker labels")
    if stats.clock_jumps > inputs.reported_clock_jumps:
        direction = stats.last_clock_jump or "backwards"
        notes.append(f"time jumped {direction} ({stats.clock_jumps} clock jumps so far): filter reset")
    disagreeing = sorted(name for name, state in pipeline.aligner.sources.items() if state.disagrees)
    if disagreeing:
        notes.append(f"clock disagrees with the other sources': {', '.join(disagreeing)} (rejected)")
    if notes:
        level = max(level, WARN)
    imus = [c for _, c in sorted(stats.sources.items()) if c.imu]
    invalid = inputs.invalid_messages
    values = {
        "state": pipeline.state.value,
        "status_message": pipeline.status_message,
        "variant": pipeline.config.variant.value,
        "model": pipeline.model.name,
        "visible_markers": str(stats.visible_markers),
        "marker_nis_mean": f"{stats.marker_nis_mean:.3f}",
        "marker_gate_scale": f"{stats.marker_gate_scale:.2f}",
        "imu_nis_mean": f"{stats.imu_nis_mean:.3f}",
        "imu_noise_scale": ",".join(
            f"{name}={gyro:.3g}/{accel:.3g}"
            for name, (gyro, accel) in zip(pipeline.model.imu_names, stats.imu_noise_scale, strict=False)
        ),
        "imu_time_offsets_ms": ",".join(
            f"{spec.name}={spec.time_offset_s * 1000.0:+.2f}" for spec in pipeline.model.imus if spec.time_offset_s
        ),
        "imu_clock_offset_ms": _imu_clock(pipeline),
        "marker_rms_residual_mm": f"{stats.marker_rms_residual_m * 1000.0:.2f}",
        "step_time_ms": f"{stats.step_time_s * 1000.0:.3f}",
        "unknown_labels": str(sum(stats.unknown_labels.values())),
        "untracked_labels": str(sum(stats.untracked_labels.values())),
        "unknown_imus": str(sum(stats.unknown_imus.values())),
        "silent_sources": ",".join(sorted(silent)),
        "clock_jumps": str(stats.clock_jumps),
        "resets": str(stats.resets),
        "late_replayed": str(stats.late_replayed),
        "empty_marker_frames_stamped_at_arrival": str(stats.arrival_stamped_frames),
        "rate_estimates": str(stats.rate_estimates),
        "silence_estimates": str(stats.silence_estimates),
        "silence_clock_skips": str(stats.silence_clock_skips),
        "windowed_imu_updates": str(stats.windowed_imu_updates),
        "imu_samples_fused_in_windows": str(stats.fused_imu_samples),
        "imu_samples_after_frame": str(stats.imu_samples_after_frame),
        "accel_samples_after_init": str(stats.accel_samples_after_init),
        "frames_interpolated": str(stats.frames_interpolated),
        "held_frames_published_as_filtered": str(stats.held_frames_published_as_filtered),
        "gyro_bias_windows": str(stats.gyro_bias_windows),
        "gyro_bias_windows_skipped": str(stats.gyro_bias_skipped),
        "gyro_bias_change_rad_s": ",".join(f"{n}={c:.4f}" for n, c in sorted(stats.gyro_bias_change_rad_s.items())),
        "accel_bias_windows": str(stats.accel_bias_windows),
        "accel_bias_windows_in_marker_gaps": str(stats.accel_bias_windows_in_marker_gaps),
        "accel_bias_windows_skipped": str(stats.accel_bias_skipped),
        "accel_bias_m_s2": ",".join(f"{n}={c:.4f}" for n, c in sorted(stats.accel_bias_change_m_s2.items())),
        "gyro_alignments": str(stats.gyro_alignments),
        "gyro_alignment_deg": ",".join(f"{n}={a:.2f}" for n, a in sorted(stats.gyro_alignment_deg.items())),
        "gated_imu_samples": ",".join(f"{c.imu}={c.gated}" for c in imus),
        "imu_stamps_dejittered": str(stats.imu_stamps_dejittered),
        "imu_dejitter_restarts": str(stats.imu_dejitter_restarts),
        "imu_stamp_jitter_ms": ",".join(f"{n}={j * 1000.0:.3f}" for n, j in sorted(stats.imu_stamp_jitter_s.items())),
        "imu_sample_gaps": ",".join(f"{c.imu}={c.sample_gaps}/{c.longest_gap_s:.3f}s" for c in imus if c.sample_gaps),
        "imu_samples_message_covariance": str(sum(c.message_covariance for c in stats.sources.values())),
        "imu_samples_configured_std": str(sum(c.configured_std for c in stats.sources.values())),
        **{name: str(n) for name, n in stats.robustness().items()},
        **{f"rejected_{key_of(reason)}": str(n) for reason, n in sorted(stats.rejections.items())},
        "invalid_messages": NOT_COUNTED if invalid is None else str(sum(invalid.values())),
        "buffered": str(pipeline.aligner.buffered),
        "internal_errors": str(inputs.internal_errors),
    }
    return DiagnosticEntry(f"{prefix}: filter", level, "; ".join([pipeline.status_message, *notes]), values)


def _imu_clock(pipeline: Pipeline) -> str:
    """The IMU clock search's state (alignment.imu_clock_window_s, pipeline/imu_clock.py)."""
    if pipeline.imu_clock is None:
        return "off (IMU time offsets configured, no IMU in use, or alignment.imu_clock_window_s 0)"
    stats = pipeline.stats
    passed = f"windows passed over: {stats.imu_clock_windows_still} still, {stats.imu_clock_windows_failed} failed"
    if math.isnan(stats.imu_clock_offset_s):
        return f"not estimated yet ({passed})"
    verdict = "applied" if stats.imu_clock_offset_applied else "not applied, within the estimate's resolution"
    text = f"{stats.imu_clock_offset_s * 1000.0:+.2f} {verdict} ({stats.imu_clock_windows} windows averaged, {passed})"
    if stats.imu_clock_changes:
        text += (
            f"; moved {stats.imu_clock_changes} time(s) by alignment.imu_clock_min_offset_s or more (the IMU check's "
            "gyro turns and the bias windows gathered on the old clock dropped)"
        )
    if stats.imu_clock_offsets_s:
        text += "; clocks: " + ", ".join(f"{k} {v * 1000.0:+.2f}" for k, v in sorted(stats.imu_clock_offsets_s.items()))
    return text


def summary_lines(entries: Sequence[DiagnosticEntry]) -> list[str]:
    """The statuses as text: per status ``name [LEVEL] message`` and an indented line of every
    ``key=value``, separated by ``; `` (what ``biomech-ekf replay`` prints)."""
    lines = []
    for name, level, message, values in entries:
        lines.append(f"{name} [{LEVEL_NAMES.get(level, level)}] {message}")
        lines.append("  " + "; ".join(f"{k}={v}" for k, v in values.items()))
    return lines
