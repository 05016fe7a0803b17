"""The IMU/segment check's integrated gyro turns (pipeline/imu_check.py): the deferred, pairwise
integration equals the product of each sample's rotation in stamp order."""

from __future__ import annotations

import numpy as np

from biomech_ekf.geometry import rotation_exp
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline.imu_check import _MAX_PENDING_STAMPS, ImuCheckConfig, ImuDisagreement


def _sequential_turns(count: int, samples: list[tuple[float, np.ndarray, np.ndarray]], interval_s: float) -> np.ndarray:
    """R ← R exp([ω]× dt) per sample, one at a time, dt = 0 where not in (0, interval_s]."""
    turns = np.tile(np.eye(3), (count, 1, 1))
    last = np.full(count, np.nan)
    for stamp, imus, gyro in samples:
        for imu, rate in zip(imus, gyro, strict=True):
            dt = stamp - last[imu]
            dt = dt if np.isfinite(dt) and 0.0 < dt <= interval_s else 0.0
            last[imu] = stamp
            turns[imu] = turns[imu] @ rotation_exp((rate * dt)[None])[0]
    return turns


def test_the_turns_are_each_imus_rotations_in_stamp_order(full_body_model: BodyModel) -> None:
    config = ImuCheckConfig()
    check = ImuDisagreement(full_body_model, config)
    count = len(full_body_model.imus)
    rng = np.random.default_rng(7)
    samples = []
    stamp = 0.0
    for step in range(2 * _MAX_PENDING_STAMPS + 37):  # folded twice on the way (bounded memory)
        stamp += 0.004 if step != 90 else 0.5  # one gap longer than interval_s: that sample's dt is 0
        imus = rng.permutation(count)[: rng.integers(1, count + 1)]  # unsynchronised: any subset, any order
        samples.append((stamp, imus, rng.normal(0.0, 3.0, (imus.size, 3))))
        check.add_imus(*samples[-1])
    assert len(check._pending) < _MAX_PENDING_STAMPS
    check._integrate()
    expected = _sequential_turns(count, samples, config.interval_s)
    np.testing.assert_allclose(check._imu_turn, expected, atol=1e-12)
    # the order matters by far more than rounding: the same samples in reverse order turn elsewhere
    reversed_order = _sequential_turns(count, [(-t, i[::-1], g[::-1]) for t, i, g in samples[::-1]], config.interval_s)
    assert np.abs(reversed_order - expected).max() > 1e-2
