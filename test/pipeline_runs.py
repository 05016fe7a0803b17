"""A simulated session through a Pipeline in arrival order, as a live node receives it, and its
joint errors after the onset of motion."""

from __future__ import annotations

import numpy as np

from biomech_ekf.evaluation import Score, score, series_from_estimates
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline.pipeline import Estimate, Pipeline
from biomech_ekf.simulation.session import SimulatedSession


def push_in_arrival_order(
    pipeline: Pipeline, session: SimulatedSession, arrival_delay_s: np.ndarray | None = None
) -> list[Estimate]:
    """Every marker frame and IMU sample pushed at arrival = stamp + ``arrival_delay_s`` (one per
    message, frames then IMU samples; None: 0), each source's messages kept in order (FIFO), then
    flushed: the estimates."""
    items = [*session.marker_frames, *session.imu_samples]
    arrival = np.array([m.stamp_s for m in items])
    if arrival_delay_s is not None:  # a transport delay; each source's messages stay in order (FIFO)
        arrival = arrival + arrival_delay_s
        sources = np.array([Pipeline.source_of(m) for m in items])
        for source in set(sources.tolist()):
            mine = np.flatnonzero(sources == source)
            mine = mine[np.argsort([items[i].stamp_s for i in mine], kind="stable")]
            arrival[mine] = np.maximum.accumulate(arrival[mine])
    estimates = []
    for i in sorted(range(len(items)), key=lambda i: (arrival[i], items[i].stamp_s, i)):
        estimates += pipeline.push(items[i], float(arrival[i]))
    return estimates + pipeline.flush()


def score_after_onset(model: BodyModel, estimates: list[Estimate], session: SimulatedSession) -> Score:
    """The estimates against the session's truth, from the onset of motion on."""
    series = series_from_estimates(estimates)
    return score(
        series,
        session.truth_series(),
        model.coordinate_kinds,
        model.coordinate_groups,
        mask=series.times_s >= session.config.still_s + session.config.onset_s,
    )
