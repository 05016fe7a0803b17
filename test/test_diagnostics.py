"""pipeline/diagnostics.py: the statuses the node publishes and the replay prints, built
generically from the pipeline's counters."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.bag.reader import read_measurements
from biomech_ekf.cli.replay import summary_lines
from biomech_ekf.measurements import ImuSample
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import diagnostics
from biomech_ekf.pipeline.pipeline import Pipeline, PipelineStats


def _run(model: BodyModel, bag: Path, end_s: float = 0.5) -> Pipeline:
    pipeline = Pipeline(model)
    for t, measurement in read_measurements(bag, imu_topics=None):
        if t >= end_s:
            break
        pipeline.push(measurement, t)
    return pipeline


def _filter_values(pipeline: Pipeline, **inputs: object) -> dict[str, str]:
    return diagnostics.statuses(pipeline, None, diagnostics.InputCounters(**inputs))[-1].values


def test_a_new_robustness_counter_shows_up_in_diagnostics_and_summary(
    rigid_body_model: BodyModel, rigid_bag: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    counted = PipelineStats.robustness
    monkeypatch.setattr(PipelineStats, "robustness", lambda self: {**counted(self), "brand_new_counter": 7})
    pipeline = _run(rigid_body_model, rigid_bag)
    assert _filter_values(pipeline)["brand_new_counter"] == "7"
    assert any("brand_new_counter=7" in line for line in summary_lines(pipeline))


def test_every_rejection_reason_and_invalid_message_is_shown(rigid_body_model: BodyModel, rigid_bag: Path) -> None:
    """Unknown IMUs, duplicate IMU samples at one stamp, undecodable messages: counted and shown."""
    pipeline = _run(rigid_body_model, rigid_bag)
    stamp = pipeline.aligner.released_until_s + 0.001
    sample = ImuSample(stamp, "body_imu", np.zeros(3), np.array([0.0, 0.0, 9.81]), source="/imu/body_imu")
    pipeline.push(sample, stamp)
    pipeline.push(sample, stamp)  # the same message again: a duplicate, dropped once
    pipeline.push(dataclasses.replace(sample, source="/imu/body_imu_copy"), stamp)  # the same IMU twice at one stamp
    pipeline.push(ImuSample(stamp, "ghost", np.zeros(3), np.zeros(3), source="/imu/ghost"), stamp)
    pipeline.flush()
    invalid: dict[str, int] = {}
    assert diagnostics.record_invalid(pipeline.stats, invalid, "markers") == 1
    values = _filter_values(pipeline, invalid_messages=invalid)
    assert values["rejected_duplicate_imu_sample_at_one_stamp"] == "1"
    assert values["duplicate_messages_dropped"] == "1"
    assert values["rejected_unknown_imu"] == "1" and values["unknown_imus"] == "1"
    assert values["rejected_invalid_message"] == "1" and values["invalid_messages"] == "1"
    summary = "\n".join(summary_lines(pipeline, invalid))
    for key in ("rejected_duplicate_imu_sample_at_one_stamp=1", "rejected_unknown_imu=1", "invalid_messages=1"):
        assert key in summary, key
    markers = next(
        e
        for e in diagnostics.statuses(pipeline, None, diagnostics.InputCounters(invalid_messages=invalid))
        if e.name.endswith("source markers")
    )
    assert markers.values["invalid"] == "1" and markers.values["rejected"] == "1"
    # a caller that did not count invalid messages says so instead of showing 0
    assert "invalid_messages=not counted" in "\n".join(summary_lines(pipeline))
