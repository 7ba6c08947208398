"""Landmarks (SLAM features) on a simulated flight built to break them: long tracks, so that
many become landmarks, with 5 % of the observations outliers."""

import numpy as np

from msckf_jax.config import with_filter
from msckf_jax.datasets.groundtruth import poses
from msckf_jax.pipeline.evaluation import ate_rmse
from msckf_jax.pipeline.initialization import nav_state_at
from msckf_jax.pipeline.online import run_tracks
from msckf_jax.sim import sequence, trajectory

DURATION_S = 30.0


def test_landmarks_with_outliers_beat_msckf_features_alone(config):
    """Figure-eight, tracks of 2-10 s, 5 % outlier observations (uniform over the image): with
    25 landmark slots the filter uses thousands of landmark observations, gates the outliers
    (NIS per dof of the fused ones near 1) and ends closer to the truth than with MSCKF features
    alone (measured: 0.027 m against 0.035 m); neither run diverges."""
    traj = trajectory.figure_eight(DURATION_S, R_bc=config.camera.R_bc)
    sim = sequence.simulate(traj, config, seed=2, duration_s=DURATION_S, prior_biases=True,
                            outlier_rate=0.05, track_length=(40, 200))
    recording = sequence.track_sequence(sim)
    nav0 = nav_state_at(sim.truth, float(recording.frame_t[0]))
    runs = {n: run_tracks(recording, with_filter(config, max_slam_features=n), nav0)
            for n in (0, 25)}
    ate = {n: ate_rmse(poses(r.t, r.p_n, r.q_nb), sim.truth) for n, r in runs.items()}
    r = runs[25].reports
    nis_per_dof = r.slam_nis.sum() / (2 * r.slam_used.sum())
    print(f"\n[landmarks, 5 % outliers] ATE {ate[25]:.4f} m with 25 landmark slots, "
          f"{ate[0]:.4f} m without; landmark observations fused {r.slam_used.sum()}, "
          f"NIS/dof {nis_per_dof:.2f}")
    assert all(run.resets == 0 for run in runs.values())
    assert r.slam_used.sum() > 1000 and 0.5 < nis_per_dof < 1.2
    assert ate[25] < ate[0] and np.all(np.isfinite(runs[25].p_n))
