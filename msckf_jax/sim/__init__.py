"""Simulator: trajectories, IMU synthesis, feature-level and photometric sequences, writers.

A Monte-Carlo run: `trajectory` (fit or generate a `Trajectory`) -> `sequence.simulate`
(`imu.synthesize_imu` + `features.simulate_tracks` + the truth at the frame times) ->
`writers` (feature-track CSV, EuRoC ground truth) or `render.write_asl` (EuRoC ASL images).
`warp.rotated_view`: the exact view of a real image under a pure camera rotation.
"""
