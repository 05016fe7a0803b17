"""Simulated sessions with exact ground truth: motions, noisy sensors, rosbag2 export.

- :class:`Motion`: smooth physiological motion of any body model, analytic ż and z̈;
- :func:`simulate_session`: markers, IMUs and force plates through the filter's own sensor
  models, plus the truth (z, ż, z̈, τ, gyro biases, gaps, still window);
- :mod:`.subject`: a subject unlike the model (segment lengths, marker placement, soft-tissue
  artefact with moving IMU straps), through :class:`SimulationConfig`;
- :func:`write_session_bag`: the session as a rosbag2 with ground-truth topics and a YAML.
"""

from biomech_ekf.simulation.bag_export import write_session_bag, write_truth_yaml
from biomech_ekf.simulation.motion import Motion, smoothstep, standing_root_height
from biomech_ekf.simulation.session import (
    SimulatedSession,
    SimulationConfig,
    Trajectory,
    plate_wrenches,
    simulate_session,
)

__all__ = [
    "Motion",
    "SimulatedSession",
    "SimulationConfig",
    "Trajectory",
    "plate_wrenches",
    "simulate_session",
    "smoothstep",
    "standing_root_height",
    "write_session_bag",
    "write_truth_yaml",
]
