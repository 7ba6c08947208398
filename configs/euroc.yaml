# EuRoC MAV (ASL/ETH) VI-Sensor: cam0 (MT9M034, 752x480 mono, 20 Hz) and ADIS16448 IMU (200 Hz).
# Camera and IMU values from the dataset's mav0/cam0/sensor.yaml and mav0/imu0/sensor.yaml.
camera:
  model: pinhole
  distortion_model: radtan
  intrinsics: [458.654, 457.296, 367.215, 248.375]          # fu, fv, cu, cv [px]
  distortion_coeffs: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]  # k1 k2 p1 p2
  resolution: [752, 480]                                    # width, height [px]
  T_body_cam:                                               # camera -> body (EuRoC T_BS)
    - [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975]
    - [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768]
    - [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949]
    - [0.0, 0.0, 0.0, 1.0]
imu:
  rate_hz: 200.0
  gravity: 9.81            # m/s^2
  max_gap_s: 0.05          # s, longer IMU gaps are propagated across with a warning
  max_bridge_s: 6.0        # s, longer ones restart the filter on their far side
  gap_gyro_density: 0.3    # rad/s/sqrt(Hz): inside a bridged gap the interpolated rate and
  gap_accel_density: 1.5   # m/s^2/sqrt(Hz)   specific force have these noise densities
topics:
  imu: /imu0
  image: /cam0/image_raw
static_init:
  duration_s: 2.0          # s of still data averaged
  max_gyro_std: 0.02       # rad/s, std of 0.1 s means
  max_accel_std: 0.2       # m/s^2, std of 0.1 s means
  max_disparity_px: 4.0    # px, median feature motion over the interval: above it the camera
                           # moved (steady motion, no acceleration): not still
dynamic_init:              # --init auto when the IMU is not still at the start
  window_s: 1.5            # s of frames and IMU solved for gravity and velocity
  refine_window_s: 3.0     # s, an accepted solution is then refined over this long a window
  min_features: 15         # features over 3 frames or more in the window
  min_accel_std: 0.1       # m/s^2, spread of 0.1 s specific-force means needed (excitation)
  max_gravity_error: 0.1   # relative error of the unconstrained gravity accepted
  refine_iterations: 10    # Gauss-Newton steps on the reprojection errors after it
  max_velocity_sigma: 0.15 # m/s, a solution less certain than this is refused
  max_tilt_sigma_deg: 2.0  # deg, likewise for roll and pitch
  max_delay_s: 10.0        # s, later windows are tried up to this long after the first frame
calibration:               # camera-IMU; t_imu = t_cam + time_offset_s
  extrinsics: false        # estimate camera.T_body_cam online
  time_offset: true        # estimate time_offset_s online
  time_offset_s: 0.0       # s (Kalibr: timeshift_cam_imu)
  sigma_rotation_deg: 1.0  # deg, prior std per axis when estimated
  sigma_translation_m: 0.02  # m, prior std per axis when estimated
  sigma_time_offset_s: 0.01  # s, prior std when estimated
  fej_hold: 0.2            # first-estimate Jacobians wait until a rotation axis's and the
                           # offset's sigmas are below this fraction of their priors (0: no wait)
filter:
  max_clones: 20
  max_features: 200
  max_imu_per_frame: 32
  max_update_features: 128  # K: features in one update, taken 8 at a time (as many as there are)
  gn_iterations: 8
  min_depth: 0.2            # m
  max_depth: 60.0           # m
  min_parallax_deg: 0.3     # deg; low-parallax features still constrain the rotation
  max_reprojection_px: 10.0 # px, of any observation of a triangulated feature
  fej: true                 # first-estimate Jacobians: no information along yaw and position
  gate: hard                # an MSCKF feature beyond the 95 % chi-square quantile: hard
                            # (rejected) or huber (down-weighted); hard is more accurate here
  max_slam_features: 25     # long tracks kept as landmarks in the state (0: MSCKF only)
  correlated_tracks: false  # a track's pixel error correlated over noise.tau_pixel frames
                            # (false: white; fits EqVIO's real tracks, not ours on rendered)
  zupt_max_disparity_px: 0.5   # px; a still frame needs this image motion at most, and
  zupt_window_s: 0.2           # s   the IMU means over this window at rest (chi-square test,
  zupt_noise_multiplier: 20.0  #     noise densities x this; rotor vibration needs ~20)
  divergence_max_sigma: 50.0   # m
  divergence_gated_frames: 20
noise:
  gyro_noise_density: 1.6968e-04     # rad/s/sqrt(Hz)   (sensor.yaml gyroscope_noise_density)
  accel_noise_density: 2.0e-03       # m/s^2/sqrt(Hz)   (accelerometer_noise_density)
  gyro_drift_noise: 1.9393e-05       # rad/s^2/sqrt(Hz) (gyroscope_random_walk)
  accel_bias_noise: 3.0e-03          # m/s^3/sqrt(Hz)   (accelerometer_random_walk)
  tau_gyro: 3600.0                   # s
  tau_accel: 3600.0                  # s
  pixel_noise: 1.0                   # px
  tau_pixel: 20.0                    # frames, with filter.correlated_tracks: a track's
                                     # pixel error correlates over this many frames
  init_sigma_attitude: 0.01          # rad
  init_sigma_velocity: 0.05          # m/s
  init_sigma_position: 0.01          # m
  init_sigma_gyro_drift: 0.01        # rad/s
  init_sigma_accel_bias: 0.1         # m/s^2
  zupt_sigma_velocity: 0.01          # m/s
