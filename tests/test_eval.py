"""``msckf-jax eval`` and the run figure, on estimates made from the shipped V1_01 ground truth
by a known rigid transform and known noise."""

import argparse
import time

import numpy as np
import pytest

from msckf_jax import eval_cli
from msckf_jax.datasets import shipped
from msckf_jax.datasets.groundtruth import GroundTruth
from msckf_jax.evaluation import ate_rmse, write_tum
from msckf_jax.geometry import quat_from_rotvec, quat_mul, so3_exp
from msckf_jax.plots import plot_run

GT_FILE = shipped("eqvio_v1_01_30s", "groundtruth_V1_01_easy.csv.gz")
N_POSES = 601  # 30 s at 20 Hz, as a run of the shipped tracks


@pytest.fixture(scope="module")
def gt(v101_groundtruth):
    return v101_groundtruth


def moved(gt: GroundTruth, rotvec, shift, noise_m=0.0, seed=0) -> GroundTruth:
    """The first `N_POSES` ground-truth poses, left-multiplied by (exp(rotvec), shift) (rad, m),
    with zero-mean Gaussian position noise of ``noise_m`` (m) per axis."""
    rotvec = np.asarray(rotvec, float)
    R = np.asarray(so3_exp(rotvec))
    q = np.asarray(quat_mul(np.asarray(quat_from_rotvec(rotvec))[None], gt.q_nb[:N_POSES]))
    noise = np.random.default_rng(seed).normal(0.0, noise_m, (N_POSES, 3))
    p = gt.p_n[:N_POSES] @ R.T + np.asarray(shift) + (noise - noise.mean(axis=0))
    nan3 = np.full((N_POSES, 3), np.nan)
    return GroundTruth(gt.t[:N_POSES], p, q, nan3, nan3, nan3)


def test_se3_ate_is_the_noise_and_matches_ate_rmse(gt):
    est = moved(gt, [0.1, -0.2, 1.0], [3.0, -1.0, 0.5], noise_m=0.05)
    exact = moved(gt, [0.1, -0.2, 1.0], [3.0, -1.0, 0.5])
    noise_rms = np.sqrt(np.mean(np.sum((est.p_n - exact.p_n) ** 2, axis=1)))
    ev = eval_cli.evaluate(est, gt)
    se3 = ev.ate["SE(3)"]
    assert se3.count == N_POSES
    # the true transform is one candidate, so the fit can only lower the error, by ~6/(3N)
    assert noise_rms * 0.99 < se3.rmse <= noise_rms + 1e-12
    ours, err = ate_rmse(est.t, est.p_n, gt.t, gt.p_n)
    assert abs(se3.rmse - ours) < 1e-6
    assert abs(se3.max - err.max()) < 1e-6 and abs(se3.mean - err.mean()) < 1e-6


def test_position_yaw_alignment_recovers_yaw_and_translation_but_not_roll(gt):
    yawed = eval_cli.evaluate(moved(gt, [0.0, 0.0, 2.5], [-4.0, 2.0, 1.0]), gt)
    assert yawed.ate["position+yaw"].rmse < 1e-9
    assert yawed.ate["SE(3)"].rmse < 1e-9
    rolled = eval_cli.evaluate(moved(gt, [0.05, 0.0, 2.5], [-4.0, 2.0, 1.0]), gt)
    assert rolled.ate["SE(3)"].rmse < 1e-9
    assert rolled.ate["position+yaw"].rmse > 0.02  # 0.05 rad of roll over a few metres


def test_rpe_of_a_rigidly_offset_trajectory_is_zero(gt):
    ev = eval_cli.evaluate(moved(gt, [0.3, -0.1, 2.0], [10.0, 5.0, -2.0]), gt)
    assert ev.rpe_delta_m == 1.0 and ev.rpe.count > 5
    assert ev.rpe.max < 1e-9
    noisy = eval_cli.evaluate(moved(gt, [0.3, -0.1, 2.0], [10.0, 5.0, -2.0], noise_m=0.05), gt)
    assert 0.03 < noisy.rpe.rmse < 0.15  # difference of two 0.05 m-per-axis noises: ~0.12 m


def _cli(*argv) -> int:
    parser = argparse.ArgumentParser(prog="msckf-jax")
    eval_cli.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["eval", *map(str, argv)])
    return args.func(args)


def test_cli_prints_the_table_and_writes_the_plot(gt, tmp_path, capsys):
    est = moved(gt, [0.0, 0.0, 1.0], [1.0, 2.0, 0.0], noise_m=0.02)
    write_tum(tmp_path / "trajectory.txt", est.t, est.p_n, est.q_nb)
    plot = tmp_path / "eval.png"
    assert _cli(tmp_path / "trajectory.txt", GT_FILE, "--plot", plot) == 0
    out = capsys.readouterr().out
    assert "SE(3) aligned" in out and "position+yaw aligned" in out and "RPE" in out
    assert plot.stat().st_size > 10_000


@pytest.mark.parametrize("content", [None, "1 2 3\n", "not a trajectory\n0 1 2 3 4 5 6 x\n",
                                     "1e9 0 0 0 0 0 0 1\n2e9 0 0 0 0 0 0 1\n"])
def test_cli_bad_estimate_is_one_line_exit_2(tmp_path, capsys, content):
    bad = tmp_path / "bad_estimate.txt"
    if content is not None:
        bad.write_text(content)
    assert _cli(bad, GT_FILE) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def _png_size(path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")


def test_plot_run_writes_a_png_quickly(gt, tmp_path):
    est = moved(gt, [0.0, 0.0, 0.5], [1.0, 0.0, 0.0], noise_m=0.03)
    P_pos = np.broadcast_to(np.diag([0.01**2, 0.02**2, 0.03**2]), (N_POSES, 3, 3))
    plot_run(tmp_path / "warm.png", est.t, est.p_n)  # first figure pays the font cache
    start = time.perf_counter()
    path = plot_run(tmp_path / "trajectory.png", est.t, est.p_n, P_pos, gt)
    assert time.perf_counter() - start < 2.0
    assert path.stat().st_size > 10_000
    assert _png_size(path) == (1200, 800) == _png_size(tmp_path / "warm.png")
