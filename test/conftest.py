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
    path = MODELS / "full_body.yaml"
    if not path.is_file():
        pytest.skip("config/models/full_body.yaml not written yet")
    return BodyModel.load(path)
