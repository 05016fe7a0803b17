"""biomech_ekf: markers and IMUs fused in one extended Kalman filter over a multibody model.

The core (``model``, ``observation``, ``estimation``, ``dynamics``, ``pipeline``,
``calibration``, ``simulation``, ``bag``) knows nothing of ROS; ``nodes`` is a thin layer over
:class:`biomech_ekf.pipeline.Pipeline`.
"""

__version__ = "0.1.0"
