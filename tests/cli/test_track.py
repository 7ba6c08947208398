"""``msckf-jax track`` on the shipped real V1_01 excerpt."""

import argparse

import numpy as np

from msckf_jax.cli import track as track_cli
from msckf_jax.datasets import shipped
from msckf_jax.datasets.tracks import load_tracks

DATASET = shipped("euroc_v1_01_micro")


def test_track_command_writes_a_replayable_csv(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    track_cli.add_parser(parser.add_subparsers())
    out = tmp_path / "tracks.csv"
    args = parser.parse_args(["track", str(DATASET), "--out", str(out)])
    assert args.func(args) == 0
    # its progress, on a stderr that is no terminal: a line every few seconds, not per frame
    assert capsys.readouterr().err.splitlines()[-1].startswith("msckf-jax: frame 12/12, ")
    seq = load_tracks(out)
    assert len(seq.frame_t) == 12 and len(seq.imu_t) == 881
    assert np.all(np.bincount(seq.obs_frame) >= 150)
    first_ids, last_ids = (seq.obs_id[seq.obs_frame == k] for k in (0, 11))
    assert np.isin(first_ids, last_ids).mean() >= 0.9  # gyro-predicted, bias from the still start
    assert seq.meta["measurement_space"] == "normalized"
