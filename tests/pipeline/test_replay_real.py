"""The backend on the real EuRoC V1_01 tracks (30 s, 601 frames), from the ground-truth start."""

import json
import re

import numpy as np
import pytest

from msckf_jax import cli
from msckf_jax.config import with_filter
from msckf_jax.core.filter import make_filter
from msckf_jax.core.state import POS
from msckf_jax.core.update import UPDATE_CHUNK
from msckf_jax.datasets import DEMO_GT, DEMO_TRACKS
from msckf_jax.datasets.groundtruth import poses
from msckf_jax.pipeline.compilation import stored
from msckf_jax.pipeline.evaluation import ate_rmse
from msckf_jax.pipeline.initialization import nav_state_at
from msckf_jax.pipeline.online import frame_program, run_frames, run_tracks
from msckf_jax.pipeline.planning import frames_by_index, imu_frame_times
from tests.helpers import compiled_variants


def v101_run_start(tracks, gt):
    return nav_state_at(gt, float(tracks.frame_t[0]))


@pytest.fixture(scope="module")
def v101_run(v101_tracks, v101_groundtruth, config):
    return run_tracks(v101_tracks, config, v101_run_start(v101_tracks, v101_groundtruth))


def test_ate_on_real_tracks(v101_run, v101_tracks, v101_groundtruth, config):
    """With landmarks (the default, 25) below GTSAM's EqVIO on the same tracks (0.027 m);
    MSCKF features alone below OpenVINS's MSCKF (FEJ, ZUPT) on them (0.050 m)."""
    msckf_only = run_tracks(v101_tracks, with_filter(config, max_slam_features=0),
                            v101_run_start(v101_tracks, v101_groundtruth))
    ate, ate_msckf = (ate_rmse(poses(r.t, r.p_n, r.q_nb), v101_groundtruth)
                      for r in (v101_run, msckf_only))
    r = v101_run.reports
    print(f"\n[V1_01 30 s, --init gt] ATE RMSE {ate:.4f} m with landmarks (MSCKF only "
          f"{ate_msckf:.4f} m), features used {r.used.sum()}, landmark updates "
          f"{r.slam_used.sum()}, NIS/dof {r.nis.sum() / r.dof.sum():.3f}, landmark NIS/dof "
          f"{r.slam_nis.sum() / (2 * r.slam_used.sum()):.3f}")
    assert len(v101_run.t) == 601
    assert np.all(np.isfinite(v101_run.p_n)) and np.all(np.isfinite(v101_run.P_imu))
    assert ate <= 0.027 and ate_msckf <= 0.050
    assert r.used.sum() > 100 and r.slam_used.sum() > 2000 and r.landmarks.max() <= 25
    assert msckf_only.reports.used.sum() > 300 and msckf_only.reports.slam_used.sum() == 0


def test_still_start_is_held(v101_run, v101_groundtruth):
    """During the first 4 s (rotors spinning, no motion) the estimate stays within 5 cm."""
    still = v101_run.t < v101_run.t[0] + 4.0
    drift = np.linalg.norm(v101_run.p_n[still] - v101_run.p_n[0], axis=1).max()
    assert v101_run.reports.still[still].mean() > 0.8
    assert drift < 0.05


def test_one_on_frame_program_for_every_update_size(v101_run, v101_tracks, v101_groundtruth,
                                                    config):
    """The run's frames update from 0 to over 8 features (more than one block of the update's
    loop) with one compiled frame program (the first frame, at the start, propagates a chunk
    of padding) and no separate propagation (no frame interval has more IMU steps than the
    frame chunk holds); a second run compiles nothing."""
    filt = make_filter(config)
    programs = [stored(frame_program(filt), "", donate=(0,)), stored(filt.propagate, "")]
    sizes = [compiled_variants(p) for p in programs]  # the cache is off: compiled jit functions
    assert sizes == [1, 0]  # 10 IMU steps a frame, in a chunk of 16
    used = v101_run.reports.used + v101_run.reports.gated + v101_run.reports.failed
    assert used.min() == 0 and used.max() > UPDATE_CHUNK
    run_tracks(v101_tracks, config, nav_state_at(v101_groundtruth, float(v101_tracks.frame_t[0])))
    assert [compiled_variants(p) for p in programs] == sizes


def test_replay_command_writes_outputs(tmp_path, capsys):
    rc = cli.main(["replay", str(DEMO_TRACKS), "--gt", str(DEMO_GT),
                   "--init", "gt", "--out", str(tmp_path)])
    assert rc == 0
    assert "ATE RMSE" in capsys.readouterr().out
    rows = np.loadtxt(tmp_path / "trajectory.txt")
    assert rows.shape == (601, 8)
    assert np.allclose(np.linalg.norm(rows[:, 4:8], axis=1), 1.0)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["frames"] == 601 and metrics["ate_rmse_m"] <= 0.05


def test_replay_names_bad_file(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("not,a,track,file\n")
    assert cli.main(["replay", str(bad), "--init", "static", "--out", str(tmp_path)]) == 2
    assert f"{bad}:1: not a feature-track CSV" in capsys.readouterr().err


def test_the_frame_after_a_divergence_goes_on_from_the_reset(v101_tracks, v101_groundtruth,
                                                             config):
    """A frame is read back (and checked) once the next is dispatched; when it diverged, the
    next is computed again, from the reset. With ``divergence_max_sigma`` 2 cm (the initial
    position sigma is 1 cm) the filter diverges every few frames, never twice in a row: the
    frame after a reset starts from its covariance (computed from the diverged state instead,
    its sigma would be over the limit too). Measured: 29 resets in 601 frames."""
    tight = with_filter(config, divergence_max_sigma=0.02)
    frames = frames_by_index(v101_tracks)
    messages = []
    run = run_frames(imu_frame_times(v101_tracks.frame_t, tight), v101_tracks.imu(),
                     lambda k, nav: frames[k], tight,
                     v101_run_start(v101_tracks, v101_groundtruth), warn=messages.append)
    diverged = [int(re.search(r"diverged at frame (\d+)", m).group(1)) for m in messages
                if "diverged" in m]
    assert run.resets == len(diverged) >= 10
    assert np.all(np.diff(diverged) > 1)
    sigma = np.sqrt(np.diagonal(run.P_imu[:, POS, POS], axis1=1, axis2=2).max(axis=1))
    assert len(run.t) == len(v101_tracks.frame_t) and np.all(sigma <= 0.02)
