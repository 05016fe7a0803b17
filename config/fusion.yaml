# Parameters of the fusion node (ros2 run biomech_ekf fusion_node --ros-args --params-file THIS),
# also read by `biomech-ekf replay --params THIS`. Every entry of the parameter table
# (biomech_ekf/pipeline/parameters.py) is here with its default; a test keeps them equal.
# Entries marked [runtime] may be changed while the node runs (ros2 param set); the others
# are read at start.
fusion_node:
  ros__parameters:
    # Model YAML (URDF + marker set + IMU set); empty = the default full-body model.
    model_file: ""
    # IMU calibration YAML from biomech-ekf calibrate / calibration_node; empty = model poses.
    calibration_file: ""
    # markers | gyro (markers + gyros) | full (markers + gyros + accelerometers).
    variant: "full"
    noise:
      # Marker position noise std (m). [runtime]
      marker_std_m: 0.002
      # Gyroscope noise std (rad/s); the floor of a message covariance. [runtime]
      gyro_std_rad_s: 0.01
      # Accelerometer noise std (m/s²); the floor of a message covariance. [runtime]
      accel_std_m_s2: 0.15
      # Accelerometer std per m/s² of its specific force beyond gravity's (scale factor, cross-axis, mounting; 0.02 = 2 %): added in quadrature to noise.accel_std_m_s2 at each sample (0 = off). [runtime]
      # (A MEMS part's sensitivity and cross-axis errors are 1-3 %. Measured at 0.02 against 0: the
      # simulator's stress motion with such errors (2 %) full 2x 0.21 -> 0.12 deg, 223 -> 71 deg/s²;
      # BROAD 15 no gap 0.42 -> 0.39 deg; with exact accelerometers it costs fast torques, stress 3x
      # 0.20 -> 0.71 N·m. docs/benchmarks.md 6m.)
      accel_relative_std: 0.02
      # Use a valid Imu message covariance, its variances raised to the stds above where below (a floor). [runtime]
      # (A driver's covariance is the sensor's noise; the floor covers the strap on the skin, the
      # mounting and the model. Measured: simulated gait full acc 39.6 -> 27.7 deg/s², stress 1x
      # 0.104 -> 0.082 deg, a subject with soft-tissue artefact and moving straps 1174 -> 571 deg/s².)
      use_message_covariance: true
      # Per-marker std, entries 'LABEL=STD_M'. [runtime]
      marker_std_overrides: [""]
      # Per-IMU std, entries 'NAME=GYRO_STD_RAD_S,ACCEL_STD_M_S2'. [runtime]
      imu_std_overrides: [""]
      # Weight of one frame in the marker variance matched to the post-fit residuals (covariance matching,
      # R = mean(eps eps^T + H P+ H^T), one factor on every marker's variance; 0 = the std as configured). [runtime]
      marker_matching_gain: 0.02
      # Smallest factor on the configured marker variance the matching may reach. [runtime]
      marker_matching_min_scale: 0.1
      # Largest factor on it (1 = never above the std). Markers noisier than their std, left at it, were read as
      # motion: markers only, 3 mm noise under the 2 mm std, accelerations 9000 deg/s², torques 90 N·m RMS on the
      # stress motion (matched: 220 deg/s², 4.3 N·m; docs/benchmarks.md). [runtime]
      marker_matching_max_scale: 25.0
      # Weight of one sample in each IMU's gyro and accelerometer variances matched to its post-fit residuals
      # (covariance matching, R = mean(eps eps^T + H P+ H^T), a factor per IMU and sensor kind on the std
      # as configured or sent; 0 = off). Opt-in: for a sensor noisier than its std (a gyro at 4x: rotation
      # error -47 %) or, with imu_matching_min_scale < 1, quieter. Off by default: strap wobble on the skin is
      # motion-correlated, not white (simulated subject 1.42 -> 1.41 deg), and on BROAD 15 it costs the
      # 10 s gap 0.96 -> 5.6 deg (docs/benchmarks.md, section 7). [runtime]
      imu_matching_gain: 0.0
      # Smallest factor on an IMU's configured (or message) variances the matching may reach (1 = never below the floor). [runtime]
      imu_matching_min_scale: 1.0
      # Largest factor on an IMU's configured (or message) variances the matching may reach. [runtime]
      imu_matching_max_scale: 100.0
    process_noise:
      # Jerk spectral density of the root translation ((m/s³)²/Hz). [runtime]
      root_translation: 30.0
      # Jerk spectral density of the root rotation ((rad/s³)²/Hz). [runtime]
      root_rotation: 300.0
      # Jerk spectral density of the joint coordinates ((rad/s³)²/Hz). [runtime]
      joint: 1000.0
      # Largest factor by which a coordinate's jerk density grows while its corrections exceed what the filter expects (covariance matching; 1 = off). [runtime]
      adaptive_max_scale: 10000.0
      # The same for a coordinate whose segment carries an IMU in use (gyro, full): its gyro measures the rates, and markers off the rigid model (skin artefact) would otherwise raise its density into z̈. [runtime]
      adaptive_max_scale_imu: 30.0
      # Weight of one update in the averaged consistency of each coordinate (≈ 1 / updates averaged). [runtime]
      adaptation_gain: 0.1
      # A coordinate no update informed for this long is unobserved (s; must exceed the marker period). [runtime]
      unobserved_after_s: 0.02
      # Time constant of the velocity and acceleration of an unobserved coordinate decaying to 0, before any motion of it was seen or with unobserved_decay_motion_ratio 0 (s). [runtime]
      unobserved_decay_s: 0.05
      # > 0: that time constant is this × σ(ż)/σ(z̈) of the coordinate's motion while observed (1/ω for a motion at ω rad/s): fast motion held sooner, slow motion carried on longer (0 = unobserved_decay_s). [runtime]
      unobserved_decay_motion_ratio: 0.4
      # The longest decay time constant unobserved_decay_motion_ratio gives (s). [runtime]
      unobserved_decay_max_s: 0.3
      # Window of the running mean z, ż and σ(ż), σ(z̈) of each coordinate while observed (s). [runtime]
      unobserved_motion_window_s: 1.0
      # Damping ratio ζ of the oscillator an unobserved coordinate follows when its observed motion oscillated (0.3-8 Hz, little drift): it continues its swing about its mean pose, then settles there (0 = the decay only; below 1). Causal filter only: the smoothed pass and the fixed lag keep their decay. [runtime]
      unobserved_oscillator_damping: 0.7
    limits:
      # Std (rad or m) of the soft URDF-limit pseudo-measurement on unobserved coordinates past a limit (0 = off). [runtime]
      joint_std: 0.05
      # A coordinate this far (rad) past a URDF limit is pulled back to it even while observed. [runtime]
      margin_rad: 0.5
      # Std (rad) of a weak neutral-posture prior in each marker update (holds what markers cannot fix; 0 = off). [runtime]
      posture_prior_std_rad: 1.0
    root_chart:
      # Re-centre the root's Euler chart when its middle angle passes this (deg; 0 = plain Euler angles).
      threshold_deg: 30.0
    joint_chart:
      # Re-centre the Euler chart of a 3-DOF joint built as three revolutes (shoulders, hips, lumbar, neck) when its middle angle passes this (deg; 0 = plain Euler angles).
      threshold_deg: 60.0
    gating:
      # Per-marker NIS (χ²(3); 16.27 = 99.9 %) above which a marker is down-weighted (Huber). [runtime]
      marker_chi2: 16.27
      # markers_only | always | off: raise marker_chi2 by the frame's lower-quartile marker NIS over χ²(3)'s (when above 1, 8 or more markers visible), so markers that all fit worse than configured (skin artefact) are not down-weighted for it, one far beyond the others still is; markers_only: only while no IMU is in use (with IMUs, markers that fit worse are better down-weighted). [runtime]
      # (Measured: a simulated subject with soft tissue, markers only 2.70 -> 2.58 deg; OpenSim's real walk, hip
      # flexion against OpenSim's IK 5.00/4.66 -> 4.69/4.33 deg; the stress suite unchanged. With IMUs, rigid
      # straps: full 0.55 -> 0.66 deg if always.)
      marker_robust_scale: "markers_only"
      # A marker above marker_chi2 and this × the median NIS of its segment's markers is rejected. [runtime]
      outlier_ratio: 25.0
      # Per-IMU NIS with accelerometers (χ²(6); 22.46 = 99.9 %) above which a sample is down-weighted; the first of a run beyond imu_spike_ratio × it is rejected as a spike. [runtime]
      imu_chi2: 22.46
      # As imu_chi2, for a gyro-only sample (χ²(3); 16.27 = 99.9 %). [runtime]
      gyro_chi2: 16.27
      # An IMU sample whose previous sample was within the gate is an isolated spike (rejected, counted) above this × imu_chi2 (gyro_chi2); nearer it, it is down-weighted like the rest of a run beyond it. [runtime]
      imu_spike_ratio: 10.0
      # Gyro samples at or above this magnitude on an axis are saturated and rejected (rad/s; 0 = unknown). [runtime]
      gyro_range_rad_s: 0.0
      # A gyro axis above this (rad/s) at a standard full scale (500-4000 deg/s), or at exactly its two previous values (then at that value too), is clipped: sample rejected (0 = off).
      clip_gyro_above_rad_s: 5.0
      # An accelerometer axis above this (m/s²) at a standard full scale (8-32 g), or at exactly its two previous values (then at that value too), is clipped (0 = off).
      clip_accel_above_m_s2: 50.0
      # An IMU's samples this long after one of its clipped samples are the burst's too: rejected (s; 0 = off).
      clip_holdoff_s: 0.05
      # A marker rejected this many frames in a row is accepted again. [runtime]
      relock_frames: 20
      # Markers the filter predicts with a larger std (m) are never rejected nor down-weighted. [runtime]
      open_above_m: 0.05
    alignment:
      # Longest a measurement waits for the other sources (s).
      max_delay_s: 0.1
      # A source silent this long stops holding the others back; a marker source silent this long has the live node predict estimates through the silence (output.rate_hz) (s).
      sensor_timeout_s: 0.5
      # A stamp this far behind the filter time is a clock jump: reset (s).
      clock_jump_s: 1.0
      # Messages of a source in a row whose stamps jumped (back by clock_jump_s, or ahead of arrival by sensor_timeout_s) that confirm the jump; the other sources then tell: most moved with it, a clock jump (reset); most did not, the source's clock disagrees (rejected). Until then rejected as late.
      jump_confirm_messages: 3
      # IMU samples stamped within this of the first of a group are fused in one update at its last stamp: per IMU the gyro samples averaged, the latest accelerometer sample (the earlier ones superseded, counted), each predicted at its own stamp through the plant. Unsynchronised IMUs, or IMUs above 1 / this, cost one kinematics pass per window instead of one per stamp; synchronised IMUs slower than 1 / this are never fused. 0: one update per distinct stamp (s).
      imu_window_s: 0.003
      # Each IMU's first sample stamped within this after a marker frame, when nearer to the frame than that IMU's previous sample, joins the frame's update (predicted at its own stamp through the plant): the estimate at the frame has the IMU sample nearest it. One IMU source or synchronised IMUs add no latency; unsynchronised ones up to 1 / this hold a frame until each has sent its first sample after it, faster ones until nothing more can come within this. Not in markers only. With output.imu_interpolation_max_s > 0: only while the IMUs are unsynchronised. 0: a frame's estimate has the IMU samples up to its stamp only (s).
      imu_after_frame_s: 0.005
      # Each IMU's header stamps of this much time are fitted to a line against its sample count (the sensor's own regular clock; lost packets skip counts), and each new stamp is replaced by the line's where they scatter about it by 0.1 ms or more (a driver stamping each sample at its arrival): a gyro stamped 1 ms off reads 1 ms of angular acceleration as rate. A regular clock's stamps pass as they came. Counted (imu_stamps_dejittered, imu_stamp_jitter_ms). Not in markers only. 0: off, stamps as they come (s).
      # (Stress motion at 2x, IMU stamps jittered by 1 ms RMS: docs/benchmarks.md 6u.)
      imu_dejitter_window_s: 1.0
      # While no IMU has a time_offset_s (calibrate --time-offsets), the IMU clock's offset from the markers' is estimated on each window of this much marker time with movement (pipeline/imu_clock.py: each IMU segment's rate from its own markers against its gyro; the median over each clock's IMUs: imu_clock_groups), every window at first, then one in 5 for the whole session (a drifting clock followed as a line), and added to every IMU stamp, ramped in, once significant. Left as stamped, 5 ms cost the full variant 4.5x its error on the stress motion and 50 ms lost the body. Not in markers only. 0: off, stamps as they come (s).
      # (Measured, docs/benchmarks.md section 6h.)
      imu_clock_window_s: 2.0
      # The IMU clock offset found is applied only from this size and 3 standard errors (of the mean over the windows, each weighted by its IMUs' spread and the 0.5 ms a window's IMUs share; with fewer than 3 IMUs from the windows' own spread, so after 2 windows): a smaller one is the estimate's resolution, the clocks agree (s).
      imu_clock_min_offset_s: 0.001
      # Which IMUs share a clock for alignment.imu_clock_window_s: 'stamps' (IMUs whose samples carry the same stamps are one system, its offset found apart from another system's; the IMUs sharing their stamps with no other are on one clock together) or 'one' (every IMU on one clock, the median over all).
      # (Full body, the legs' IMUs on a second system 21.3 ms late: 0.039 deg from 7 s, one clock for all 1.05 deg; docs/benchmarks.md 6l.)
      imu_clock_groups: "stamps"
      # Insert a late measurement by re-filtering from history.
      smooth_lagged_data: false
      # How far back smooth_lagged_data reaches (s).
      history_length_s: 0.5
    init:
      # Largest IK marker residual accepted for initialisation (m).
      max_rms_m: 0.02
    divergence:
      # Marker residual (m) that, held for divergence.frames frames, means diverged: re-initialise.
      marker_rms_m: 0.05
      # Frames the marker residual must stay above marker_rms_m.
      frames: 10
      # Largest |ż| (rad/s or m/s) of a state published; beyond: re-initialise.
      max_speed: 100.0
      # Largest |z̈| (rad/s² or m/s²) of a state published; beyond: re-initialise.
      max_acceleration: 10000.0
      # Largest joint torque (N·m) published; beyond: re-initialise.
      max_joint_torque_nm: 10000.0
      # Largest root residual (N or N·m) published; beyond: re-initialise.
      max_root_residual: 100000.0
    imu_check:
      # Window (s) over which each IMU's rate of turn is compared with every IMU segment's (from its markers); an IMU matching another segment much better than its own is dropped, warned once (0 = off).
      window_s: 1.0
      # Time (s) between the segments' marker fits; each IMU's integrated turn is compared with theirs over it.
      interval_s: 0.25
      # An IMU is dropped when its error against its own segment exceeds this times that against another's.
      ratio: 3.0
      # ... and exceeds this mean error (rad/s): below it, no IMU is ever dropped.
      min_error_rad_s: 0.5
      # A segment's rate counts while its visible markers (at least 3) fit it within this RMS (m).
      max_fit_rms_m: 0.01
      # Each IMU's gyro turn is also compared as a rotation, in its calibrated frame, with its segment's (an IMU swapped with one on a segment turning alike); a mount off by this (deg) is tolerated (180 = that test off).
      mount_tolerance_deg: 5.0
      # An IMU found turned by more than this (deg) on its segment since its calibration (a strap that slipped) has its samples rotated back, from its segment's markers; counted and warned (0 = off). (Simulated full body, a thigh IMU turned 30 deg at 6 s: 2 re-initialisations and 3.4 deg RMS before; found 29.8 deg 1.25 s later, 0.2 deg.)
      realign_deg: 8.0
      # Window (s) of segment and gyro turns a slip is estimated from (confirmed by the next one unless clear).
      realign_window_s: 1.0
      # Every this much stamp time (s) each gyro's turns of the last 30 s are fitted to its segment's marker turns, to find its axes off the calibrated mount (a gyro chip's own misalignment); 0 = off, the calibrated mount kept for the gyro. (BROAD 15, full variant: its gyro is 1.5 deg off the optical frame; 10 s gap 0.54 -> 0.37 deg.)
      gyro_align_window_s: 5.0
      # Fraction of a significant change of a gyro's alignment applied (0-1].
      gyro_align_gain: 1.0
      # Largest turn (deg) of a gyro's axes from its accelerometer's; beyond: held there, counted, warned.
      gyro_align_max_deg: 5.0
    gyro_bias:
      # Window (s) over which each IMU's integrated gyro is compared with the filter's turn of it, to follow its bias after the calibration (warm-up drift); 0 = off, the calibrated biases kept. (Simulated full body, every bias stepped 0.02 rad/s at 6 s: 0.43 deg RMS from 16 s off, 0.15 deg on; BROAD 02 in a 10 s gap 0.56 -> 0.44 deg.)
      window_s: 5.0
      # Fraction of each window's bias estimate applied (0-1].
      gain: 0.3
      # Largest change (rad/s) of a gyro bias from its calibrated value; beyond: held there, counted, warned.
      max_change_rad_s: 0.1
    accel_bias:
      # Window (s) over which each accelerometer's specific force, integrated in the world frame, is compared with the filter's velocity change of its point while marker frames come, to follow its bias (full variant); 0 = off, no accelerometer bias. (Simulated hand-held object, |b| 0.15 m/s²: found within 0.01 m/s² in 20 s, a 3 s marker gap's position error 298 -> 21 mm; BROAD 15 full variant, 10 s gap smoothed 0.44 -> 0.38 deg.)
      window_s: 1.0
      # Fraction of each window's accelerometer bias estimate applied (0-1].
      gain: 0.1
      # Largest accelerometer bias (m/s²) followed; beyond: held there, counted, warned.
      max_change_m_s2: 1.0
      # A window with a longer time (s) without a marker frame is not used (in a marker gap the filter's velocity is the integrated accelerometer itself); counted.
      max_marker_gap_s: 0.1
    markers:
      # Treat a marker at exactly (0, 0, 0) as occluded (some Vicon bridges); false: rejected as impossible, counted.
      zero_is_occluded: false
    topics:
      # visualization_msgs/MarkerArray input topic.
      markers: "markers"
      # mocap4r2_msgs/Markers input topic (empty = off; needs mocap4r2_msgs).
      mocap4r2_markers: ""
      # sensor_msgs/Imu topics; empty = 'imu/<name>' for every IMU of the model.
      imus: [""]
    # SensorDataQoS history depth of every subscription.
    qos_depth: 50
    frames:
      # Frame id of the mocap world (estimated markers are published in it).
      world: "world"
    # JointState rate; 0 = one per marker frame processed.
    publish_rate_hz: 0.0
    output:
      # Publish the std of every coordinate's q, q̇ and τ on joint_state_std (q̇, τ: linearised, ≈ 50 µs a frame).
      std: true
      # While no marker frame comes for longer than 1/rate_hz (stamps), an estimate after an IMU update, at most rate_hz; with no IMU update either (markers only), one predicted every 1/rate_hz; 0 = off.
      # (A silent marker source does not stop the output; with markers slower than rate_hz the
      # estimates between their frames are published too.)
      rate_hz: 100.0
      # A marker frame between two IMU updates at most this far apart (stamps) is published after the later one, its accelerations interpolated linearly between theirs and its torques recomputed from them: the plant holds z̈ constant between IMU stamps, so a frame between them had the last one's, extrapolated. Adds up to an IMU period of latency; a frame at an IMU stamp (synchronised IMUs) is published at once, unchanged. Not in markers only, nor with smoothing or alignment.smooth_lagged_data. While the IMUs are synchronised among themselves (their last samples at one stamp) it replaces alignment.imu_after_frame_s, which serves unsynchronised ones. 0 = off (s).
      # (Markers 120 Hz, IMUs 100 Hz, stress motion 2x, full: torque 0.88 -> 0.19 N·m; IMUs sampled with the frames
      # and unsynchronised IMUs identical; docs/benchmarks.md 6i.)
      imu_interpolation_max_s: 0.025
    smoothing:
      # Fixed-lag RTS smoothing: each estimate published this long (stamp time) after its measurement, with its stamp, smoothed by the data of that lag (s; 0 = off: the filtered estimate at once).
      # (Latency for accuracy, full body, markers only: 0.05 s halves the acceleration error, 1 mm
      # 280 -> 140 deg/s², and the angle error; torques stay causal-like. README "Smoothing".)
      lag_s: 0.0
      # With smoothing.lag_s > 0: factor on every process_noise jerk density of the forward filter (the lag corrects its lag; smaller densities, smoother accelerations; 1 = the causal filter's).
      # (Markers only, 50 ms: 0.3 took the gait's acceleration error from 200 to 171 deg/s² at
      # 3 mm, 120 to 97 at 1 mm; fast stress motion 170 -> 181, against 475 causal.)
      lag_process_noise_scale: 0.3
      # replay --smooth: factor on the joints' process_noise jerk density in the smoothed pass (no lag to fight; 1 = the filter's).
      process_noise_scale: 0.1
      # replay --smooth: factor on the root's process_noise jerk densities in the smoothed pass.
      root_process_noise_scale: 0.01
      # replay --smooth: while no marker is used for over 0.1 s (a total marker gap, the IMUs alone) the root's jerk densities are the causal filter's, not the smoothed pass's stiffer ones. (Simulated hand-held object at 2x, 10 s total gap, full variant: 0.125 -> 0.060 deg, the causal filter 0.067.)
      marker_gap_causal_root: true
      # replay --smooth: a joint's jerk density × min(this / its mass-matrix diagonal at the neutral pose, 10) (kg·m²; 0 = unweighted).
      inertia_reference_kg_m2: 0.2
      # replay --smooth: keep the adaptive process noise in the smoothed pass.
      adaptive_process_noise: false
      # replay --smooth: keep it on the coordinates of segments with an IMU in use, up to the causal filter's ceiling (process_noise.adaptive_max_scale_imu × the causal density).
      # (The smoothed pass's root density, 0.01 × the causal's, is no fast hand-held motion's: without
      # it, BROAD 15's IMU samples were down-weighted by the thousand and the smoothed orientation
      # was 2.1-10 deg off where the causal filter is 0.5-0.6; with it 0.5-0.6.)
      adaptive_process_noise_imu: true
      # replay --smooth: the same on every other coordinate (markers only: all of them), up to the causal filter's ceiling (process_noise.adaptive_max_scale × the causal density); a segment whose markers are all missing keeps smoothing.unseen_process_noise_max.
      # (Markers only, the stiff prior lost fast motion: BROAD 15 smoothed 3.1 deg with 110
      # re-initialisations where the causal filter is 0.35; with it 0.87, none. Stress 3x: 2.7 -> 0.28
      # deg; gait 0.139 -> 0.131 deg, torque 0.17 -> 0.20 N.m (the pipeline: 0.24). docs/benchmarks.md S5.)
      adaptive_process_noise_without_imu: true
      # replay --smooth, with smoothing.adaptive_process_noise_imu / _without_imu: a coordinate's jerk density grows only while its averaged consistency ratio (E[Δz²] over its expected value, 1 when consistent) is above this (the causal filter, and an unseen segment's coordinates without an IMU: 2).
      # (A stiff prior's forward pass lags, and its corrections are larger than it expects: the
      # backward pass corrects that. 10 (corrections ~3 std on average) is a prior the motion does
      # not fit: gait unchanged (gyro variant: 2 gave 6x its torque error), fast motion followed.)
      adaptive_grow_ratio: 10.0
      # replay --smooth: time constant of the rates of a coordinate without markers in the smoothed pass (s).
      unobserved_decay_s: 0.3
      # replay --smooth: a coordinate's gap longer than this is filtered again with the rates' time constant unobserved_decay_s (long_gap_s / length)^long_gap_exponent and a stationary model (s; 0 = never).
      # (2 s forearm gap, gait: 11.7 -> 5.9 deg against linear interpolation's 6.4; README "Smoothing".)
      long_gap_s: 1.2
      # replay --smooth: the same for the root's coordinates, which only a total marker gap (every marker gone) leaves without markers: long from this length (s; 0 = smoothing.long_gap_s).
      # (Markers only, a rigid body whose markers all vanish for 0.5-1 s: the 0.3 s memory carried the
      # ends' rates into excursions of twice holding the last pose at 3x the stress speed; BROAD 15's
      # shaken box 84.7 -> 16.2 deg in its 1 s gaps, the causal filter 17.8. docs/benchmarks.md S5c.)
      long_gap_root_s: 0.4
      # replay --smooth: a model without joints (a hand-held object: no joint torque for the stiff prior to serve) is smoothed on the causal filter's own jerk densities and adaptive process noise.
      # (BROAD's real box, markers only, every marker seen: 0.67 / 0.87 -> 0.24 / 0.26 deg, the causal
      # filter 0.34 / 0.36; the smoothed full pass at or below the causal filter in every gap. S7.)
      causal_prior_without_joints: true
      # replay --smooth: exponent of the long gaps' shorter time constant (see smoothing.long_gap_s).
      long_gap_exponent: 3.5
      # replay --smooth: window of the running variances of ż, z̈ a long gap's stationary model keeps (s; 0 = none: the decayed white jerk).
      stationary_gap_window_s: 2.0
      # replay --smooth: a segment none of whose markers is seen has its own and its child segments' joint coordinates keep an adaptive process noise up to this factor (1 = none).
      # (1 s shank gap: knee within ±2 std 77 -> 100 %, angle 0.13 -> 0.07 deg.)
      unseen_process_noise_max: 2.0
      # replay --smooth: the τ std from the whole smoothed covariance, the jerk prior of the coordinates the markers see included (false: without it, the marker noise's and the gaps' share only).
      # (That prior's jerk above the smoother's bandwidth is ~5/6 of the z̈ variance and no torque
      # error: all markers visible, τ within ±2 std 100 % with it; README "Smoothing".)
      torque_std_observed_jerk: false
    force_plates:
      # Force plate names; each needs force_plates.<name>.{topic, segment, origin_m, rpy_rad}.
      names: [""]
      # Example plate (add its name to force_plates.names):
      # left:
      #   topic: force_plate/left      # geometry_msgs/WrenchStamped (N, N·m in its frame_id)
      #   segment: l_foot              # the segment the plate pushes on
      #   origin_m: [0.0, 0.0, 0.0]    # plate origin in the world frame (m)
      #   rpy_rad: [0.0, 0.0, 0.0]     # plate orientation in the world frame (rad)
