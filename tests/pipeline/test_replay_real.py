"""The backend on the real EuRoC V1_01 tracks (30 s, 601 frames), from the ground-truth start."""

import json

import numpy as np
import pytest

from msckf_jax import cli
from msckf_jax.core.filter import make_filter
from msckf_jax.datasets import DEMO_GT, DEMO_TRACKS
from msckf_jax.datasets.groundtruth import poses
from msckf_jax.pipeline.evaluation import ate_rmse
from msckf_jax.pipeline.initialization import nav_state_at
from msckf_jax.pipeline.online import run_tracks
from msckf_jax.pipeline.planning import bucket_sizes
from tests.helpers import compiled_variants


@pytest.fixture(scope="module")
def v101_run(v101_tracks, v101_groundtruth, config):
    nav0 = nav_state_at(v101_groundtruth, float(v101_tracks.frame_t[0]))
    return run_tracks(v101_tracks, config, nav0)


def test_ate_on_real_tracks(v101_run, v101_groundtruth):
    ate = ate_rmse(poses(v101_run.t, v101_run.p_n, v101_run.q_nb), v101_groundtruth)
    print(f"\n[V1_01 30 s, --init gt] ATE RMSE {ate:.4f} m, "
          f"features used {v101_run.reports.used.sum()}, "
          f"NIS/dof {v101_run.reports.nis.sum() / v101_run.reports.dof.sum():.3f}")
    assert len(v101_run.t) == 601
    assert np.all(np.isfinite(v101_run.p_n)) and np.all(np.isfinite(v101_run.P_imu))
    assert ate <= 0.050  # OpenVINS (MSCKF features, FEJ, with ZUPT) on the same tracks: 0.050 m
    assert v101_run.reports.used.sum() > 300


def test_still_start_is_held(v101_run, v101_groundtruth):
    """During the first 4 s (rotors spinning, no motion) the estimate stays within 5 cm."""
    still = v101_run.t < v101_run.t[0] + 4.0
    drift = np.linalg.norm(v101_run.p_n[still] - v101_run.p_n[0], axis=1).max()
    assert v101_run.reports.still[still].mean() > 0.8
    assert drift < 0.05


def test_bounded_compiled_variants(v101_run, v101_tracks, v101_groundtruth, config):
    """At most one on_frame variant per update bucket (0, 8, 16, ..., K); a second run compiles
    nothing."""
    filt = make_filter(config)
    sizes = (compiled_variants(filt.propagate), compiled_variants(filt.on_frame))
    assert sizes[1] <= len(bucket_sizes(config.filter.max_update_features)) == 6
    run_tracks(v101_tracks, config, nav_state_at(v101_groundtruth, float(v101_tracks.frame_t[0])))
    assert (compiled_variants(filt.propagate), compiled_variants(filt.on_frame)) == sizes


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
