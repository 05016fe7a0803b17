"""The one table of tunables, shared by the fusion node (declared ROS parameters) and the CLI.

A parameter file is ROS 2 parameter YAML (``fusion_node: ros__parameters: {...}``, nested
mappings flattened with dots), so ``--params`` of ``biomech-ekf replay`` and ``--ros-args
--params-file`` of the node read the same file. ``config/fusion.yaml`` documents every entry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import yaml

from biomech_ekf.dynamics.inverse_dynamics import ForcePlate
from biomech_ekf.errors import ConfigError
from biomech_ekf.estimation.ekf import ROBUST_SCALE_MODES, FilterConfig
from biomech_ekf.model.resources import config_dir as config_dir  # re-exported
from biomech_ekf.model.resources import default_model_file as default_model_file  # re-exported
from biomech_ekf.pipeline.accel_bias import AccelBiasConfig
from biomech_ekf.pipeline.gyro_bias import GyroBiasConfig
from biomech_ekf.pipeline.imu_check import ImuCheckConfig
from biomech_ekf.pipeline.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.smoothing import SmoothingConfig
from biomech_ekf.pipeline.time_alignment import AlignmentConfig


@dataclass(frozen=True)
class Parameter:
    """One declared parameter: default, meaning, and whether it may change at run time."""

    name: str
    default: Any
    description: str
    runtime: bool = False  # noise-type parameters take effect while running
    allow_zero: bool = False  # 0 is a meaning (off, unknown), not a mistake
    below: float | None = None  # a number must stay below this (None: no upper bound)
    at_least: float | None = None  # ... and at or above this (None: any positive number)
    at_most: float | None = None  # ... and at or below this (None: no upper bound)


# Defaults of the filter and pipeline tunables are the dataclasses' own (written once, there).
_F = FilterConfig()
_P = PipelineConfig()
_S = SmoothingConfig()

PARAMETERS: tuple[Parameter, ...] = (
    Parameter("model_file", "", "Model YAML (URDF + marker set + IMU set); empty = the default full-body model."),
    Parameter(
        "calibration_file",
        "",
        "IMU calibration YAML from biomech-ekf calibrate / calibration_node; empty = model poses.",
    ),
    Parameter("variant", "full", "markers | gyro (markers + gyros) | full (markers + gyros + accelerometers)."),
    Parameter("noise.marker_std_m", _F.marker_std_m, "Marker position noise std (m).", True),
    Parameter(
        "noise.gyro_std_rad_s",
        _F.gyro_std_rad_s,
        "Gyroscope noise std (rad/s); the floor of a message covariance.",
        True,
    ),
    Parameter(
        "noise.accel_std_m_s2",
        _F.accel_std_m_s2,
        "Accelerometer noise std (m/s²); the floor of a message covariance.",
        True,
    ),
    Parameter(
        "noise.accel_relative_std",
        _F.accel_relative_std,
        "Accelerometer std per m/s² of its specific force beyond gravity's (scale factor, cross-axis, mounting; "
        "0.02 = 2 %): added in quadrature to noise.accel_std_m_s2 at each sample (0 = off).",
        True,
        allow_zero=True,
        below=1.0,
    ),
    Parameter(
        "noise.use_message_covariance",
        _F.use_message_covariance,
        "Use a valid Imu message covariance, its variances raised to the stds above where below (a floor).",
        True,
    ),
    Parameter("noise.marker_std_overrides", [""], "Per-marker std, entries 'LABEL=STD_M'.", True),
    Parameter("noise.imu_std_overrides", [""], "Per-IMU std, entries 'NAME=GYRO_STD_RAD_S,ACCEL_STD_M_S2'.", True),
    Parameter(
        "process_noise.root_translation",
        _F.jerk_psd_root_translation,
        "Jerk spectral density of the root translation ((m/s³)²/Hz).",
        True,
    ),
    Parameter(
        "process_noise.root_rotation",
        _F.jerk_psd_root_rotation,
        "Jerk spectral density of the root rotation ((rad/s³)²/Hz).",
        True,
    ),
    Parameter(
        "process_noise.joint", _F.jerk_psd_joint, "Jerk spectral density of the joint coordinates ((rad/s³)²/Hz).", True
    ),
    Parameter(
        "process_noise.adaptive_max_scale",
        _F.adaptive_process_noise_max,
        "Largest factor by which a coordinate's jerk density grows while its corrections exceed what the "
        "filter expects (covariance matching; 1 = off).",
        True,
    ),
    Parameter(
        "process_noise.adaptive_max_scale_imu",
        _F.adaptive_process_noise_max_imu,
        "The same for a coordinate whose segment carries an IMU in use (gyro, full): its gyro measures the "
        "rates, and markers off the rigid model (skin artefact) would otherwise raise its density into z̈.",
        True,
    ),
    Parameter(
        "process_noise.adaptation_gain",
        _F.adaptation_gain,
        "Weight of one update in the averaged consistency of each coordinate (≈ 1 / updates averaged).",
        True,
    ),
    Parameter(
        "noise.marker_matching_gain",
        _F.marker_noise_gain,
        "Weight of one frame in the marker variance matched to the post-fit residuals (0 = the std as configured).",
        True,
        allow_zero=True,
    ),
    Parameter(
        "noise.marker_matching_min_scale",
        _F.marker_noise_scale_min,
        "Smallest factor on the configured marker variance the matching may reach.",
        True,
        at_most=1.0,
    ),
    Parameter(
        "noise.marker_matching_max_scale",
        _F.marker_noise_scale_max,
        "Largest factor on the configured marker variance the matching may reach (1 = never above the std).",
        True,
        at_least=1.0,
    ),
    Parameter(
        "noise.imu_matching_gain",
        _F.imu_noise_gain,
        "Weight of one sample in each IMU's gyro and accelerometer variances matched to its post-fit residuals "
        "(0 = the std as configured or sent; opt-in).",
        True,
        allow_zero=True,
    ),
    Parameter(
        "noise.imu_matching_min_scale",
        _F.imu_noise_scale_min,
        "Smallest factor on an IMU's configured (or message) variances the matching may reach (1 = never below "
        "the floor).",
        True,
    ),
    Parameter(
        "noise.imu_matching_max_scale",
        _F.imu_noise_scale_max,
        "Largest factor on an IMU's configured (or message) variances the matching may reach.",
        True,
    ),
    Parameter(
        "process_noise.unobserved_after_s",
        _F.unobserved_after_s,
        "A coordinate no update informed for this long is unobserved (s; must exceed the marker period).",
        True,
    ),
    Parameter(
        "process_noise.unobserved_decay_s",
        _F.unobserved_decay_s,
        "Time constant of the velocity and acceleration of an unobserved coordinate decaying to 0, "
        "before any motion of it was seen or with unobserved_decay_motion_ratio 0 (s).",
        True,
    ),
    Parameter(
        "process_noise.unobserved_decay_motion_ratio",
        _F.unobserved_decay_motion_ratio,
        "> 0: that time constant is this × σ(ż)/σ(z̈) of the coordinate's motion while observed (1/ω for "
        "a motion at ω rad/s): fast motion held sooner, slow motion carried on longer (0 = unobserved_decay_s).",
        True,
        True,
    ),
    Parameter(
        "process_noise.unobserved_decay_max_s",
        _F.unobserved_decay_max_s,
        "The longest decay time constant unobserved_decay_motion_ratio gives (s).",
        True,
    ),
    Parameter(
        "process_noise.unobserved_motion_window_s",
        _F.unobserved_motion_window_s,
        "Window of the running mean z, ż and σ(ż), σ(z̈) of each coordinate while observed (s).",
        True,
    ),
    Parameter(
        "process_noise.unobserved_oscillator_damping",
        _F.unobserved_oscillator_damping,
        "Damping ratio ζ of the oscillator an unobserved coordinate follows when its observed motion oscillated "
        "(0.3-8 Hz, little drift): it continues its swing about its mean pose, then settles there (0 = the decay "
        "only; below 1). Causal filter only: the smoothed pass and the fixed lag keep their decay.",
        True,
        allow_zero=True,
        below=1.0,
    ),
    Parameter(
        "limits.joint_std",
        _F.joint_limit_std,
        "Std (rad or m) of the soft URDF-limit pseudo-measurement on unobserved coordinates past a limit (0 = off).",
        True,
        allow_zero=True,
    ),
    Parameter(
        "limits.margin_rad",
        _F.joint_limit_margin_rad,
        "A coordinate this far (rad) past a URDF limit is pulled back to it even while observed.",
        True,
    ),
    Parameter(
        "limits.posture_prior_std_rad",
        _F.posture_prior_std_rad,
        "Std (rad) of a weak neutral-posture prior in each marker update (holds what markers cannot fix; 0 = off).",
        True,
        allow_zero=True,
    ),
    Parameter(
        "root_chart.threshold_deg",
        _F.root_chart_threshold_deg,
        "Re-centre the root's Euler chart when its middle angle passes this (deg; 0 = plain Euler angles).",
        allow_zero=True,
    ),
    Parameter(
        "joint_chart.threshold_deg",
        _F.joint_chart_threshold_deg,
        "Re-centre the Euler chart of a 3-DOF joint built as three revolutes (shoulders, hips, lumbar, neck) "
        "when its middle angle passes this (deg; 0 = plain Euler angles).",
        allow_zero=True,
    ),
    Parameter(
        "gating.marker_chi2",
        _F.gate_chi2_marker,
        "Per-marker NIS (χ²(3); 16.27 = 99.9 %) above which a marker is down-weighted (Huber).",
        True,
    ),
    Parameter(
        "gating.marker_robust_scale",
        _F.gate_marker_robust_scale,
        "markers_only | always | off: raise marker_chi2 by the frame's lower-quartile marker NIS over χ²(3)'s "
        "(when above 1, 8 or more markers visible), so markers that all fit worse than configured (skin "
        "artefact) are not down-weighted for it, one far beyond the others still is; markers_only: only "
        "while no IMU is in use (with IMUs, markers that fit worse are better down-weighted).",
        True,
    ),
    Parameter(
        "gating.outlier_ratio",
        _F.outlier_ratio,
        "A marker above marker_chi2 and this × the median NIS of its segment's markers is rejected.",
        True,
    ),
    Parameter(
        "gating.imu_chi2",
        _F.gate_chi2_imu,
        "Per-IMU NIS with accelerometers (χ²(6); 22.46 = 99.9 %) above which a sample is down-weighted; "
        "the first of a run beyond imu_spike_ratio × it is rejected as a spike.",
        True,
    ),
    Parameter(
        "gating.gyro_chi2",
        _F.gate_chi2_gyro,
        "As imu_chi2, for a gyro-only sample (χ²(3); 16.27 = 99.9 %).",
        True,
    ),
    Parameter(
        "gating.imu_spike_ratio",
        _F.imu_spike_ratio,
        "An IMU sample whose previous sample was within the gate is an isolated spike (rejected, counted) "
        "above this × imu_chi2 (gyro_chi2); nearer it, it is down-weighted like the rest of a run beyond it.",
        True,
    ),
    Parameter(
        "gating.gyro_range_rad_s",
        _F.gyro_range_rad_s,
        "Gyro samples at or above this magnitude on an axis are saturated and rejected (rad/s; 0 = unknown).",
        True,
        allow_zero=True,
    ),
    Parameter(
        "gating.clip_gyro_above_rad_s",
        _P.clip_gyro_above_rad_s,
        "A gyro axis above this (rad/s) at a standard full scale (500-4000 deg/s), or at exactly its two previous "
        "values (then at that value too), is clipped: sample rejected (0 = off).",
        allow_zero=True,
    ),
    Parameter(
        "gating.clip_accel_above_m_s2",
        _P.clip_accel_above_m_s2,
        "An accelerometer axis above this (m/s²) at a standard full scale (8-32 g), or at exactly its two previous "
        "values (then at that value too), is clipped (0 = off).",
        allow_zero=True,
    ),
    Parameter(
        "gating.clip_holdoff_s",
        _P.clip_holdoff_s,
        "An IMU's samples this long after one of its clipped samples are the burst's too: rejected (s; 0 = off).",
        allow_zero=True,
    ),
    Parameter(
        "gating.relock_frames", _F.relock_frames, "A marker rejected this many frames in a row is accepted again.", True
    ),
    Parameter(
        "gating.open_above_m",
        _F.gate_open_above_m,
        "Markers the filter predicts with a larger std (m) are never rejected nor down-weighted.",
        True,
    ),
    Parameter("alignment.max_delay_s", 0.1, "Longest a measurement waits for the other sources (s)."),
    Parameter(
        "alignment.sensor_timeout_s",
        0.5,
        "A source silent this long stops holding the others back; a marker source silent this long has the live "
        "node predict estimates through the silence (output.rate_hz) (s).",
    ),
    Parameter("alignment.clock_jump_s", 1.0, "A stamp this far behind the filter time is a clock jump: reset (s)."),
    Parameter(
        "alignment.jump_confirm_messages",
        AlignmentConfig().jump_confirm_messages,
        "Messages of a source in a row whose stamps jumped (back by clock_jump_s, or ahead of arrival by "
        "sensor_timeout_s) that confirm the jump; the other sources then tell: most moved with it, a clock jump "
        "(reset); most did not, the source's clock disagrees (rejected). Until then rejected as late.",
    ),
    Parameter(
        "alignment.imu_window_s",
        AlignmentConfig().imu_window_s,
        "IMU samples stamped within this of the first of a group are fused in one update at its last stamp: per "
        "IMU the gyro samples averaged, the latest accelerometer sample (the earlier ones superseded, counted), each "
        "predicted at its own stamp through the plant. Unsynchronised IMUs, or IMUs above 1 / this, cost one "
        "kinematics pass per window instead of one per stamp; synchronised IMUs slower than 1 / this are never fused. "
        "0: one update per distinct stamp (s).",
        allow_zero=True,
    ),
    Parameter(
        "alignment.imu_after_frame_s",
        AlignmentConfig().imu_after_frame_s,
        "Each IMU's first sample stamped within this after a marker frame, when nearer to the frame than that IMU's "
        "previous sample, joins the frame's update (predicted at its own stamp through the plant): the estimate at "
        "the frame has the IMU sample nearest it. One IMU source or synchronised IMUs add no latency; unsynchronised "
        "ones up to 1 / this hold a frame until each has sent its first sample after it, faster ones until nothing "
        "more can come within this. Not in markers only. With output.imu_interpolation_max_s > 0: only while the IMUs "
        "are unsynchronised. 0: a frame's estimate has the IMU samples up to its stamp only (s).",
        allow_zero=True,
    ),
    Parameter(
        "alignment.imu_dejitter_window_s",
        AlignmentConfig().imu_dejitter_window_s,
        "Each IMU's header stamps of this much time are fitted to a line against its sample count (the sensor's "
        "own regular clock; lost packets skip counts), and each new stamp is replaced by the line's where they "
        "scatter about it by 0.1 ms or more (a driver stamping each sample at its arrival): a gyro stamped 1 ms off "
        "reads 1 ms of angular acceleration as rate. A regular clock's stamps pass as they came. Counted "
        "(imu_stamps_dejittered, imu_stamp_jitter_ms). Not in markers only. 0: off, stamps as they come (s).",
        allow_zero=True,
    ),
    Parameter(
        "alignment.imu_clock_window_s",
        AlignmentConfig().imu_clock_window_s,
        "While no IMU has a time_offset_s (calibrate --time-offsets), the IMU clock's offset from the markers' is "
        "estimated on each window of this much marker time with movement (pipeline/imu_clock.py: each IMU "
        "segment's rate from its own markers against its gyro; the median over each clock's IMUs: imu_clock_groups), "
        "every window at "
        "first, then one in 5 for the whole session (a drifting clock followed as a line), and added to every IMU "
        "stamp, ramped in, once significant. Left as stamped, 5 ms cost the "
        "full variant 4.5x its error on the stress motion and 50 ms lost the body. Not in markers only. 0: off, "
        "stamps as they come (s).",
        allow_zero=True,
    ),
    Parameter(
        "alignment.imu_clock_min_offset_s",
        AlignmentConfig().imu_clock_min_offset_s,
        "The IMU clock offset found is applied only from this size and 3 standard errors (of the mean over the "
        "windows, each weighted by its IMUs' spread and the 0.5 ms a window's IMUs share; with fewer than 3 IMUs "
        "from the windows' own spread, so after 2 windows): a smaller one is the estimate's resolution, the "
        "clocks agree (s).",
        allow_zero=True,
    ),
    Parameter(
        "alignment.imu_clock_groups",
        AlignmentConfig().imu_clock_groups,
        "Which IMUs share a clock for alignment.imu_clock_window_s: 'stamps' (IMUs whose samples carry the same "
        "stamps are one system, its offset found apart from another system's; the IMUs sharing their stamps with no "
        "other are on one clock together) or 'one' (every IMU on one clock, the median over all).",
    ),
    Parameter("alignment.smooth_lagged_data", False, "Insert a late measurement by re-filtering from history."),
    Parameter("alignment.history_length_s", 0.5, "How far back smooth_lagged_data reaches (s)."),
    Parameter("init.max_rms_m", _P.init_max_rms_m, "Largest IK marker residual accepted for initialisation (m)."),
    Parameter(
        "divergence.marker_rms_m",
        _P.divergence_rms_m,
        "Marker residual (m) that, held for divergence.frames frames, means diverged: re-initialise.",
    ),
    Parameter("divergence.frames", _P.divergence_frames, "Frames the marker residual must stay above marker_rms_m."),
    Parameter(
        "divergence.max_speed", _P.max_speed, "Largest |ż| (rad/s or m/s) of a state published; beyond: re-initialise."
    ),
    Parameter(
        "divergence.max_acceleration",
        _P.max_acceleration,
        "Largest |z̈| (rad/s² or m/s²) of a state published; beyond: re-initialise.",
    ),
    Parameter(
        "divergence.max_joint_torque_nm",
        _P.max_joint_torque_nm,
        "Largest joint torque (N·m) published; beyond: re-initialise.",
    ),
    Parameter(
        "divergence.max_root_residual",
        _P.max_root_residual,
        "Largest root residual (N or N·m) published; beyond: re-initialise.",
    ),
    Parameter(
        "imu_check.window_s",
        _P.imu_check.window_s,
        "Window (s) over which each IMU's rate of turn is compared with every IMU segment's (from its markers); "
        "an IMU matching another segment much better than its own is dropped, warned once (0 = off).",
        allow_zero=True,
    ),
    Parameter(
        "imu_check.interval_s",
        _P.imu_check.interval_s,
        "Time (s) between the segments' marker fits; each IMU's integrated turn is compared with theirs over it.",
    ),
    Parameter(
        "imu_check.ratio",
        _P.imu_check.ratio,
        "An IMU is dropped when its error against its own segment exceeds this times that against another's.",
    ),
    Parameter(
        "imu_check.min_error_rad_s",
        _P.imu_check.min_error_rad_s,
        "... and exceeds this mean error (rad/s): below it, no IMU is ever dropped.",
    ),
    Parameter(
        "imu_check.max_fit_rms_m",
        _P.imu_check.max_fit_rms_m,
        "A segment's rate counts while its visible markers (at least 3) fit it within this RMS (m).",
    ),
    Parameter(
        "imu_check.mount_tolerance_deg",
        _P.imu_check.mount_tolerance_deg,
        "Each IMU's gyro turn is also compared as a rotation, in its calibrated frame, with its segment's (an IMU "
        "swapped with one on a segment turning alike); a mount off by this (deg) is tolerated (180 = that test off).",
        allow_zero=True,
    ),
    Parameter(
        "imu_check.realign_deg",
        _P.imu_check.realign_deg,
        "An IMU found turned by more than this (deg) on its segment since its calibration (a strap that slipped) "
        "has its samples rotated back, from its segment's markers; counted and warned (0 = off).",
        allow_zero=True,
    ),
    Parameter(
        "imu_check.realign_window_s",
        _P.imu_check.realign_window_s,
        "Window (s) of segment and gyro turns a slip is estimated from (confirmed by the next one unless clear).",
    ),
    Parameter(
        "imu_check.gyro_align_window_s",
        _P.imu_check.gyro_align_window_s,
        "Every this much stamp time (s) each gyro's turns of the last 30 s are fitted to its segment's marker turns, "
        "to find its axes off the calibrated mount (a gyro chip's own misalignment); 0 = off, the calibrated mount "
        "kept for the gyro.",
        allow_zero=True,
    ),
    Parameter(
        "imu_check.gyro_align_gain",
        _P.imu_check.gyro_align_gain,
        "Fraction of a significant change of a gyro's alignment applied (0-1].",
    ),
    Parameter(
        "imu_check.gyro_align_max_deg",
        _P.imu_check.gyro_align_max_deg,
        "Largest turn (deg) of a gyro's axes from its accelerometer's; beyond: held there, counted, warned.",
    ),
    Parameter(
        "gyro_bias.window_s",
        _P.gyro_bias.window_s,
        "Window (s) over which each IMU's integrated gyro is compared with the filter's turn of it, to follow its "
        "bias after the calibration (warm-up drift); 0 = off, the calibrated biases kept.",
        allow_zero=True,
    ),
    Parameter(
        "gyro_bias.gain",
        _P.gyro_bias.gain,
        "Fraction of each window's bias estimate applied (0-1].",
    ),
    Parameter(
        "gyro_bias.max_change_rad_s",
        _P.gyro_bias.max_change_rad_s,
        "Largest change (rad/s) of a gyro bias from its calibrated value; beyond: held there, counted, warned.",
    ),
    Parameter(
        "accel_bias.window_s",
        _P.accel_bias.window_s,
        "Window (s) over which each accelerometer's specific force, integrated in the world frame, is compared with "
        "the filter's velocity change of its point while marker frames come, to follow its bias (full variant); "
        "0 = off, no accelerometer bias.",
        allow_zero=True,
    ),
    Parameter(
        "accel_bias.gain",
        _P.accel_bias.gain,
        "Fraction of each window's accelerometer bias estimate applied (0-1].",
    ),
    Parameter(
        "accel_bias.max_change_m_s2",
        _P.accel_bias.max_change_m_s2,
        "Largest accelerometer bias (m/s²) followed; beyond: held there, counted, warned.",
    ),
    Parameter(
        "accel_bias.max_marker_gap_s",
        _P.accel_bias.max_marker_gap_s,
        "A window with a longer time (s) without a marker frame is not used (in a marker gap the filter's velocity "
        "is the integrated accelerometer itself); counted.",
    ),
    Parameter(
        "markers.zero_is_occluded",
        False,
        "Treat a marker at exactly (0, 0, 0) as occluded (some Vicon bridges); false: rejected as impossible, counted.",
    ),
    Parameter("topics.markers", "markers", "visualization_msgs/MarkerArray input topic."),
    Parameter("topics.mocap4r2_markers", "", "mocap4r2_msgs/Markers input topic (empty = off; needs mocap4r2_msgs)."),
    Parameter("topics.imus", [""], "sensor_msgs/Imu topics; empty = 'imu/<name>' for every IMU of the model."),
    Parameter("qos_depth", 50, "SensorDataQoS history depth of every subscription."),
    Parameter("frames.world", "world", "Frame id of the mocap world (estimated markers are published in it)."),
    Parameter("publish_rate_hz", 0.0, "JointState rate; 0 = one per marker frame processed.", allow_zero=True),
    Parameter(
        "output.std",
        _P.with_std,
        "Publish the std of every coordinate's q, q̇ and τ on joint_state_std (q̇, τ: linearised, ≈ 50 µs a frame).",
    ),
    Parameter(
        "output.rate_hz",
        _P.output_rate_hz,
        "While no marker frame comes for longer than 1/rate_hz (stamps), an estimate after an IMU update, "
        "at most rate_hz; with no IMU update either (markers only), one predicted every 1/rate_hz; 0 = off.",
        allow_zero=True,
    ),
    Parameter(
        "output.imu_interpolation_max_s",
        _P.imu_interpolation_max_s,
        "A marker frame between two IMU updates at most this far apart (stamps) is published after the later one, "
        "its accelerations interpolated linearly between theirs and its torques recomputed from them: the plant "
        "holds z̈ constant between IMU stamps, so a frame between them had the last one's, extrapolated. Adds up to "
        "an IMU period of latency; a frame at an IMU stamp (synchronised IMUs) is published at once, unchanged. Not "
        "in markers only, nor with smoothing or alignment.smooth_lagged_data. While the IMUs are synchronised among "
        "themselves (their last samples at one stamp) it replaces alignment.imu_after_frame_s, which serves "
        "unsynchronised ones. 0 = off (s).",
        allow_zero=True,
    ),
    Parameter(
        "smoothing.lag_s",
        _P.smoothing_lag_s,
        "Fixed-lag RTS smoothing: each estimate published this long (stamp time) after its measurement, with its "
        "stamp, smoothed by the data of that lag (s; 0 = off: the filtered estimate at once).",
        allow_zero=True,
    ),
    Parameter(
        "smoothing.lag_process_noise_scale",
        _P.smoothing_lag_process_noise_scale,
        "With smoothing.lag_s > 0: factor on every process_noise jerk density of the forward filter (the lag "
        "corrects its lag; smaller densities, smoother accelerations; 1 = the causal filter's).",
    ),
    Parameter(
        "smoothing.process_noise_scale",
        _S.process_noise_scale,
        "replay --smooth: factor on the joints' process_noise jerk density in the smoothed pass (no lag to fight; "
        "1 = the filter's).",
    ),
    Parameter(
        "smoothing.root_process_noise_scale",
        _S.root_process_noise_scale,
        "replay --smooth: factor on the root's process_noise jerk densities in the smoothed pass.",
    ),
    Parameter(
        "smoothing.marker_gap_causal_root",
        _S.marker_gap_causal_root,
        "replay --smooth: while no marker is used for over 0.1 s (a total marker gap, the IMUs alone) the root's "
        "jerk densities are the causal filter's, not the smoothed pass's stiffer ones.",
    ),
    Parameter(
        "smoothing.inertia_reference_kg_m2",
        _S.inertia_reference_kg_m2,
        "replay --smooth: a joint's jerk density × min(this / its mass-matrix diagonal at the neutral pose, 10) "
        "(kg·m²; 0 = unweighted).",
        allow_zero=True,
    ),
    Parameter(
        "smoothing.adaptive_process_noise",
        _S.adaptive_process_noise,
        "replay --smooth: keep the adaptive process noise in the smoothed pass.",
    ),
    Parameter(
        "smoothing.adaptive_process_noise_imu",
        _S.adaptive_process_noise_imu,
        "replay --smooth: keep it on the coordinates of segments with an IMU in use, up to the causal filter's "
        "ceiling (process_noise.adaptive_max_scale_imu × the causal density).",
    ),
    Parameter(
        "smoothing.adaptive_process_noise_without_imu",
        _S.adaptive_process_noise_without_imu,
        "replay --smooth: the same on every other coordinate (markers only: all of them), up to the causal "
        "filter's ceiling (process_noise.adaptive_max_scale × the causal density); a segment whose markers are all "
        "missing keeps smoothing.unseen_process_noise_max.",
    ),
    Parameter(
        "smoothing.adaptive_grow_ratio",
        _S.adaptive_grow_ratio,
        "replay --smooth, with smoothing.adaptive_process_noise_imu / _without_imu: a coordinate's jerk density grows "
        "only while its averaged consistency ratio (E[Δz²] over its expected value, 1 when consistent) is above this "
        "(the causal filter, and an unseen segment's coordinates without an IMU: 2).",
    ),
    Parameter(
        "smoothing.unobserved_decay_s",
        _S.unobserved_decay_s,
        "replay --smooth: time constant of the rates of a coordinate without markers in the smoothed pass (s).",
    ),
    Parameter(
        "smoothing.long_gap_s",
        _S.long_gap_s,
        "replay --smooth: a coordinate's gap longer than this is filtered again with the rates' time constant "
        "unobserved_decay_s (long_gap_s / length)^long_gap_exponent and a stationary model (s; 0 = never).",
        allow_zero=True,
    ),
    Parameter(
        "smoothing.long_gap_root_s",
        _S.long_gap_root_s,
        "replay --smooth: the same for the root's coordinates, which only a total marker gap (every marker gone) "
        "leaves without markers: long from this length (s; 0 = smoothing.long_gap_s).",
        allow_zero=True,
    ),
    Parameter(
        "smoothing.causal_prior_without_joints",
        _S.causal_prior_without_joints,
        "replay --smooth: a model without joints (a hand-held object: no joint torque for the stiff prior to "
        "serve) is smoothed on the causal filter's own jerk densities and adaptive process noise.",
    ),
    Parameter(
        "smoothing.long_gap_exponent",
        _S.long_gap_exponent,
        "replay --smooth: exponent of the long gaps' shorter time constant (see smoothing.long_gap_s).",
    ),
    Parameter(
        "smoothing.stationary_gap_window_s",
        _S.stationary_gap_window_s,
        "replay --smooth: window of the running variances of ż, z̈ a long gap's stationary model keeps (s; "
        "0 = none: the decayed white jerk).",
        allow_zero=True,
    ),
    Parameter(
        "smoothing.unseen_process_noise_max",
        _S.unseen_process_noise_max,
        "replay --smooth: a segment none of whose markers is seen has its own and its child segments' joint "
        "coordinates keep an adaptive process noise up to this factor (1 = none).",
    ),
    Parameter(
        "smoothing.torque_std_observed_jerk",
        _S.torque_std_observed_jerk,
        "replay --smooth: the τ std from the whole smoothed covariance, the jerk prior of the coordinates the "
        "markers see included (false: without it, the marker noise's and the gaps' share only).",
    ),
    Parameter(
        "force_plates.names",
        [""],
        "Force plate names; each needs force_plates.<name>.{topic, segment, origin_m, rpy_rad}.",
    ),
)

_BY_NAME = {p.name: p for p in PARAMETERS}


def flatten(mapping: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping → dotted keys (as ROS 2 reads parameter files)."""
    flat: dict[str, Any] = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def load_parameter_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping of a ROS 2 parameter YAML file; ConfigError (one line) when the file is missing,
    not UTF-8 text (a binary file), not YAML, or not a mapping of node names (what ``rclpy.init``
    would refuse with an RCLError traceback)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"parameter file {path} does not exist.")
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not a text (UTF-8) file ({exc.reason} at byte {exc.start}); give a YAML file."
        ) from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(exc).split())}).") from exc
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected 'NODE_NAME: ros__parameters: {{...}}' (see config/fusion.yaml).")
    _check_node_sections(path, raw, "")
    return raw


def _check_node_sections(path: Path, mapping: dict[Any, Any], namespace: str) -> None:
    """What rcl's parameter-file parser refuses: a value where a node (or namespace) mapping is
    due, ``ros__parameters`` that is no mapping, a list of mixed types or of lists/mappings."""
    for key, value in mapping.items():
        name = f"{namespace}{key}"
        if key == "ros__parameters":
            if not isinstance(value, dict):
                raise ConfigError(f"{path}: '{name}' must be a mapping of parameter names to values.")
            for parameter, item in flatten(value).items():
                if isinstance(item, list):
                    _check_list(path, parameter, item)
        elif not isinstance(value, dict):
            raise ConfigError(
                f"{path}: '{name}' holds a value where a node is due; write 'NODE_NAME: ros__parameters: {{...}}'."
            )
        else:
            _check_node_sections(path, value, f"{name}/")


def _check_list(path: Path, name: str, items: list[Any]) -> None:
    """A list parameter: every element a bool, an int, a float or a string, all of one type (rcl)."""
    kinds = set()
    for item in items:
        if isinstance(item, str) and isinstance(_float_text(item), float):
            item = float(item)  # 1e5: a double to rcl, a string to PyYAML
        if not isinstance(item, (bool, int, float, str)):
            raise ConfigError(
                f"{path}: parameter {name} = {items!r}: list elements must be numbers, strings or booleans."
            )
        kinds.add(type(item))
    if len(kinds) > 1:
        raise ConfigError(f"{path}: parameter {name} = {items!r}: every element of a list must be of one type.")


def read_parameter_file(path: str | Path, node_name: str = "fusion_node") -> dict[str, Any]:
    """Parameters of ``node_name`` (or ``/**``) in a ROS 2 parameter YAML, flattened."""
    path = Path(path)
    raw = load_parameter_yaml(path)
    section = raw.get(node_name) or raw.get(f"/{node_name}") or raw.get("/**") or {}
    params = section.get("ros__parameters") if isinstance(section, dict) else None
    if params is None:
        raise ConfigError(f"{path}: no '{node_name}: ros__parameters:' section.")
    return flatten(params)


def check_values(values: dict[str, Any]) -> dict[str, Any]:
    """Defaults filled in, unknown names and wrong types refused with the reason."""
    # ROS 2 cannot declare an empty string array, so list defaults hold one "" that means "none".
    merged = {p.name: [v for v in p.default if v] if isinstance(p.default, list) else p.default for p in PARAMETERS}
    for name, value in values.items():
        if name.startswith("force_plates.") and name != "force_plates.names":
            merged[name] = value
            continue
        spec = _BY_NAME.get(name)
        if spec is None:
            raise ConfigError(f"unknown parameter '{name}'; see config/fusion.yaml for the declared ones.")
        merged[name] = _coerce(spec, value)
    return merged


def _coerce(spec: Parameter, value: Any) -> Any:
    default = spec.default
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"parameter {spec.name} = {value!r}: must be true or false.")
        return value
    if isinstance(default, (int, float)):
        if isinstance(default, float) and isinstance(value, str):
            value = _float_text(value)  # YAML 1.1 (PyYAML) reads 1e5 as a string
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"parameter {spec.name} = {value!r}: must be a finite number.")
        if isinstance(default, int) and not isinstance(value, int):
            # int(0.5) would be 0 (relock_frames 0 = gating off): a count is written as an integer.
            raise ConfigError(f"parameter {spec.name} = {value!r}: must be a whole number (write it as {default}).")
        if value < 0 or (value == 0 and not spec.allow_zero):
            raise ConfigError(f"parameter {spec.name} = {value!r}: must be positive.")
        if spec.below is not None and value >= spec.below:
            raise ConfigError(f"parameter {spec.name} = {value!r}: must be below {spec.below:g}.")
        if spec.at_least is not None and value < spec.at_least:
            raise ConfigError(f"parameter {spec.name} = {value!r}: must be at least {spec.at_least:g}.")
        if spec.at_most is not None and value > spec.at_most:
            raise ConfigError(f"parameter {spec.name} = {value!r}: must be at most {spec.at_most:g}.")
        return type(default)(value)
    if isinstance(default, list):
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"parameter {spec.name} = {value!r}: must be a list of strings.")
        return [v for v in value if v]
    if not isinstance(value, str):
        raise ConfigError(f"parameter {spec.name} = {value!r}: must be a string.")
    return value


def _float_text(text: str) -> float | str:
    """The number of a float written in a form YAML 1.1 leaves a string (``1e5``, ``3.0E-4``);
    the text itself when it is no number (refused by the caller with the value)."""
    try:
        return float(text.strip())
    except ValueError:
        return text


def _overrides(name: str, entries: list[str], width: int) -> dict[str, tuple[float, ...]]:
    parsed = {}
    for entry in entries:
        key, sep, numbers = entry.partition("=")
        try:
            values = tuple(float(v) for v in numbers.split(","))
        except ValueError:
            values = ()
        if not sep or len(values) != width or not all(math.isfinite(v) and v > 0 for v in values):
            raise ConfigError(f"parameter {name} entry '{entry}': expected 'NAME=" + ",".join(["STD"] * width) + "'.")
        parsed[key.strip()] = values
    return parsed


#: The parameters handed unchanged to a config field: name -> (config class, field).
#: :func:`filter_config`, :func:`pipeline_config` and :func:`smoothing_config` pass these and
#: convert the others (overrides, counts, the variant, force plates, the alignment).
PASSED_TO_CONFIG: dict[str, tuple[type, str]] = {
    "noise.marker_std_m": (FilterConfig, "marker_std_m"),
    "noise.gyro_std_rad_s": (FilterConfig, "gyro_std_rad_s"),
    "noise.accel_std_m_s2": (FilterConfig, "accel_std_m_s2"),
    "noise.accel_relative_std": (FilterConfig, "accel_relative_std"),
    "noise.use_message_covariance": (FilterConfig, "use_message_covariance"),
    "process_noise.root_translation": (FilterConfig, "jerk_psd_root_translation"),
    "process_noise.root_rotation": (FilterConfig, "jerk_psd_root_rotation"),
    "process_noise.joint": (FilterConfig, "jerk_psd_joint"),
    "process_noise.adaptive_max_scale": (FilterConfig, "adaptive_process_noise_max"),
    "process_noise.adaptive_max_scale_imu": (FilterConfig, "adaptive_process_noise_max_imu"),
    "gating.marker_chi2": (FilterConfig, "gate_chi2_marker"),
    "gating.marker_robust_scale": (FilterConfig, "gate_marker_robust_scale"),
    "gating.imu_chi2": (FilterConfig, "gate_chi2_imu"),
    "gating.gyro_chi2": (FilterConfig, "gate_chi2_gyro"),
    "gating.imu_spike_ratio": (FilterConfig, "imu_spike_ratio"),
    "gating.open_above_m": (FilterConfig, "gate_open_above_m"),
    "process_noise.adaptation_gain": (FilterConfig, "adaptation_gain"),
    "noise.marker_matching_gain": (FilterConfig, "marker_noise_gain"),
    "noise.marker_matching_min_scale": (FilterConfig, "marker_noise_scale_min"),
    "noise.marker_matching_max_scale": (FilterConfig, "marker_noise_scale_max"),
    "noise.imu_matching_gain": (FilterConfig, "imu_noise_gain"),
    "noise.imu_matching_min_scale": (FilterConfig, "imu_noise_scale_min"),
    "noise.imu_matching_max_scale": (FilterConfig, "imu_noise_scale_max"),
    "process_noise.unobserved_after_s": (FilterConfig, "unobserved_after_s"),
    "process_noise.unobserved_decay_s": (FilterConfig, "unobserved_decay_s"),
    "process_noise.unobserved_decay_motion_ratio": (FilterConfig, "unobserved_decay_motion_ratio"),
    "process_noise.unobserved_decay_max_s": (FilterConfig, "unobserved_decay_max_s"),
    "process_noise.unobserved_motion_window_s": (FilterConfig, "unobserved_motion_window_s"),
    "process_noise.unobserved_oscillator_damping": (FilterConfig, "unobserved_oscillator_damping"),
    "limits.joint_std": (FilterConfig, "joint_limit_std"),
    "limits.margin_rad": (FilterConfig, "joint_limit_margin_rad"),
    "limits.posture_prior_std_rad": (FilterConfig, "posture_prior_std_rad"),
    "root_chart.threshold_deg": (FilterConfig, "root_chart_threshold_deg"),
    "joint_chart.threshold_deg": (FilterConfig, "joint_chart_threshold_deg"),
    "gating.outlier_ratio": (FilterConfig, "outlier_ratio"),
    "gating.gyro_range_rad_s": (FilterConfig, "gyro_range_rad_s"),
    "init.max_rms_m": (PipelineConfig, "init_max_rms_m"),
    "divergence.marker_rms_m": (PipelineConfig, "divergence_rms_m"),
    "divergence.max_speed": (PipelineConfig, "max_speed"),
    "divergence.max_acceleration": (PipelineConfig, "max_acceleration"),
    "divergence.max_joint_torque_nm": (PipelineConfig, "max_joint_torque_nm"),
    "divergence.max_root_residual": (PipelineConfig, "max_root_residual"),
    "gating.clip_gyro_above_rad_s": (PipelineConfig, "clip_gyro_above_rad_s"),
    "gating.clip_accel_above_m_s2": (PipelineConfig, "clip_accel_above_m_s2"),
    "gating.clip_holdoff_s": (PipelineConfig, "clip_holdoff_s"),
    "output.rate_hz": (PipelineConfig, "output_rate_hz"),
    "output.std": (PipelineConfig, "with_std"),
    "output.imu_interpolation_max_s": (PipelineConfig, "imu_interpolation_max_s"),
    "smoothing.lag_s": (PipelineConfig, "smoothing_lag_s"),
    "smoothing.lag_process_noise_scale": (PipelineConfig, "smoothing_lag_process_noise_scale"),
    "smoothing.process_noise_scale": (SmoothingConfig, "process_noise_scale"),
    "smoothing.root_process_noise_scale": (SmoothingConfig, "root_process_noise_scale"),
    "smoothing.marker_gap_causal_root": (SmoothingConfig, "marker_gap_causal_root"),
    "smoothing.inertia_reference_kg_m2": (SmoothingConfig, "inertia_reference_kg_m2"),
    "smoothing.adaptive_process_noise": (SmoothingConfig, "adaptive_process_noise"),
    "smoothing.adaptive_process_noise_imu": (SmoothingConfig, "adaptive_process_noise_imu"),
    "smoothing.adaptive_process_noise_without_imu": (SmoothingConfig, "adaptive_process_noise_without_imu"),
    "smoothing.adaptive_grow_ratio": (SmoothingConfig, "adaptive_grow_ratio"),
    "smoothing.unobserved_decay_s": (SmoothingConfig, "unobserved_decay_s"),
    "smoothing.long_gap_s": (SmoothingConfig, "long_gap_s"),
    "smoothing.long_gap_root_s": (SmoothingConfig, "long_gap_root_s"),
    "smoothing.long_gap_exponent": (SmoothingConfig, "long_gap_exponent"),
    "smoothing.stationary_gap_window_s": (SmoothingConfig, "stationary_gap_window_s"),
    "smoothing.unseen_process_noise_max": (SmoothingConfig, "unseen_process_noise_max"),
    "smoothing.torque_std_observed_jerk": (SmoothingConfig, "torque_std_observed_jerk"),
    "smoothing.causal_prior_without_joints": (SmoothingConfig, "causal_prior_without_joints"),
}


def _passed(values: dict[str, Any], config: type) -> dict[str, Any]:
    """The keyword arguments of ``config`` that :data:`PASSED_TO_CONFIG` takes from ``values``."""
    return {field: values[name] for name, (owner, field) in PASSED_TO_CONFIG.items() if owner is config}


def _section(values: dict[str, Any], prefix: str, config: type) -> dict[str, Any]:
    """The keyword arguments of the dataclass ``config`` whose every field is the parameter
    ``<prefix>.<field>``."""
    return {f.name: values[f"{prefix}.{f.name}"] for f in fields(config)}


def filter_config(values: dict[str, Any]) -> FilterConfig:
    """FilterConfig from checked parameter values."""
    _robust_scale_mode(values)
    markers = _overrides("noise.marker_std_overrides", values["noise.marker_std_overrides"], 1)
    imus = _overrides("noise.imu_std_overrides", values["noise.imu_std_overrides"], 2)
    return FilterConfig(
        **_passed(values, FilterConfig),
        marker_std_overrides_m={k: v[0] for k, v in markers.items()},
        gyro_std_overrides_rad_s={k: v[0] for k, v in imus.items()},
        accel_std_overrides_m_s2={k: v[1] for k, v in imus.items()},
        relock_frames=int(values["gating.relock_frames"]),
    )


def _robust_scale_mode(values: dict[str, Any]) -> None:
    mode = values["gating.marker_robust_scale"]
    if mode not in ROBUST_SCALE_MODES:
        raise ConfigError(
            f"parameter gating.marker_robust_scale = {mode!r}: use one of {', '.join(ROBUST_SCALE_MODES)}."
        )


def force_plates(values: dict[str, Any]) -> tuple[tuple[ForcePlate, ...], dict[str, str]]:
    """Force plates and the topic → plate map from ``force_plates.<name>.*`` parameters."""
    plates = []
    by_topic = {}
    for name in values["force_plates.names"]:
        prefix = f"force_plates.{name}."
        segment = values.get(prefix + "segment")
        topic = values.get(prefix + "topic", f"force_plate/{name}")
        if not isinstance(segment, str) or not segment:
            raise ConfigError(f"force plate '{name}' needs {prefix}segment (the segment it pushes on).")
        origin = np.asarray(values.get(prefix + "origin_m", [0.0, 0.0, 0.0]), dtype=float)
        rpy = np.asarray(values.get(prefix + "rpy_rad", [0.0, 0.0, 0.0]), dtype=float)
        if origin.shape != (3,) or rpy.shape != (3,) or not np.all(np.isfinite(np.r_[origin, rpy])):
            raise ConfigError(f"force plate '{name}': origin_m and rpy_rad must be 3 finite numbers each.")
        plates.append(ForcePlate(name, segment, origin, pin.rpy.rpyToMatrix(*rpy)))
        by_topic[str(topic).lstrip("/")] = name
    return tuple(plates), by_topic


def pipeline_config(values: dict[str, Any]) -> PipelineConfig:
    """PipelineConfig from checked parameter values."""
    plates, by_topic = force_plates(values)
    return PipelineConfig(
        **_passed(values, PipelineConfig),
        variant=Variant.parse(values["variant"]),
        filter=filter_config(values),
        alignment=AlignmentConfig(
            max_delay_s=values["alignment.max_delay_s"],
            sensor_timeout_s=values["alignment.sensor_timeout_s"],
            clock_jump_s=values["alignment.clock_jump_s"],
            jump_confirm_messages=int(values["alignment.jump_confirm_messages"]),
            smooth_lagged_data=values["alignment.smooth_lagged_data"],
            history_length_s=values["alignment.history_length_s"],
            imu_window_s=values["alignment.imu_window_s"],
            imu_after_frame_s=values["alignment.imu_after_frame_s"],
            imu_clock_window_s=values["alignment.imu_clock_window_s"],
            imu_clock_min_offset_s=values["alignment.imu_clock_min_offset_s"],
            imu_clock_groups=values["alignment.imu_clock_groups"],
            imu_dejitter_window_s=values["alignment.imu_dejitter_window_s"],
        ),
        imu_check=ImuCheckConfig(**_section(values, "imu_check", ImuCheckConfig)),
        gyro_bias=GyroBiasConfig(**_section(values, "gyro_bias", GyroBiasConfig)),
        accel_bias=AccelBiasConfig(**_section(values, "accel_bias", AccelBiasConfig)),
        divergence_frames=int(values["divergence.frames"]),
        force_plates=plates,
        plate_by_source=by_topic,
    )


def smoothing_config(values: dict[str, Any]) -> SmoothingConfig:
    """The smoothed pass's prior (``replay --smooth``) from checked parameter values."""
    return SmoothingConfig(**_passed(values, SmoothingConfig))


def with_variant(config: PipelineConfig, variant: str | None) -> PipelineConfig:
    """The config with another variant (CLI --variant over the file)."""
    return config if variant is None else replace(config, variant=Variant.parse(variant))
