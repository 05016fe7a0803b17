"""Shared fixtures: the shipped models, loaded once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest
from threadpoolctl import threadpool_limits

from biomech_ekf.model.body_model import BodyModel

CONFIG = Path(__file__).resolve().parents[1] / "config"
MODELS = CONFIG / "models"

# Small dense matrices: one BLAS thread is faster than two fighting over two cores.
threadpool_limits(limits=1, user_api="blas")


@pytest.fixture(scope="session")
def rigid_body_model() -> BodyModel:
    return BodyModel.load(MODELS / "rigid_body" / "rigid_body.yaml")


@pytest.fixture(scope="session")
def full_body_model() -> BodyModel:
    """The shipped full-body model: it must load (a lost or broken file fails, never skips)."""
    return BodyModel.load(MODELS / "full_body.yaml")


# --- ROS node tests (test/ros_harness.py; rclpy is imported only when these fixtures are used) ---
@pytest.fixture(scope="session")
def rigid_bag(tmp_path_factory: pytest.TempPathFactory, rigid_body_model: BodyModel) -> Path:
    """A 4 s simulated rigid-body session (100 Hz markers, 200 Hz IMU) as a rosbag2 with truth."""
    from biomech_ekf.simulation import SimulationConfig, simulate_session, write_session_bag

    session = simulate_session(rigid_body_model, SimulationConfig(duration_s=4.0, still_s=0.5, onset_s=0.5, seed=1))
    return write_session_bag(session, rigid_body_model, tmp_path_factory.mktemp("rigid") / "bag")


@pytest.fixture
def ros():
    """A RosSession (own rclpy Context, executor thread); closed after the test."""
    import ros_harness

    session = ros_harness.RosSession()
    try:
        yield session
    finally:
        session.close()
