"""``msckf-jax eval`` and the run figure, on estimates made from the shipped V1_01 ground truth
by a known rigid transform and known noise."""

import argparse
import os
import subprocess
import sys

import numpy as np
import pytest

from msckf_jax.cli import evaluate as eval_cli
from msckf_jax.cli.plots import plot_run
from msckf_jax.datasets import DEMO_GT as GT_FILE
from msckf_jax.datasets.tum import write_tum
from tests.helpers import N_POSES, moved


@pytest.fixture(scope="module")
def gt(v101_groundtruth):
    return v101_groundtruth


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


def test_the_console_command_flushes_its_output_and_keeps_its_exit_code(gt, tmp_path):
    """``python -m msckf_jax`` (the ``msckf-jax`` script's `entry`) ends the process without the
    interpreter's teardown: what the command printed still arrives (stdout is a pipe here, so
    it is buffered until the flush), with the command's exit code, 0 or 2."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    est = moved(gt, [0.0, 0.0, 1.0], [1.0, 2.0, 0.0], noise_m=0.02)
    write_tum(tmp_path / "trajectory.txt", est.t, est.p_n, est.q_nb)

    def command(*argv):
        return subprocess.run([sys.executable, "-m", "msckf_jax", "eval", *map(str, argv)],
                              capture_output=True, text=True, timeout=300, env=env)

    done = command(tmp_path / "trajectory.txt", GT_FILE)
    assert done.returncode == 0 and "SE(3) aligned" in done.stdout and "RPE" in done.stdout
    failed = command(tmp_path / "missing.txt", GT_FILE)
    assert failed.returncode == 2 and "missing.txt" in failed.stderr


def test_plot_run_writes_a_png(gt, tmp_path):
    est = moved(gt, [0.0, 0.0, 0.5], [1.0, 0.0, 0.0], noise_m=0.03)
    P_pos = np.broadcast_to(np.diag([0.01**2, 0.02**2, 0.03**2]), (N_POSES, 3, 3))
    plot_run(tmp_path / "warm.png", est.t, est.p_n)  # without covariance or ground truth
    path = plot_run(tmp_path / "trajectory.png", est.t, est.p_n, P_pos, gt)
    assert path.stat().st_size > 10_000
    assert _png_size(path) == (1200, 800) == _png_size(tmp_path / "warm.png")
