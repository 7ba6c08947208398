"""Images -> frontend -> filter -> ATE on a rendered 20 s flight (`msckf-jax run`), from its
EuRoC ASL folder and from the ROS1 bag of the same recording."""

import json

import numpy as np

from msckf_jax import cli
from msckf_jax.cli import simulate as sim_cli


def test_rendered_sequence_end_to_end_asl_and_bag(tmp_path, capsys):
    sim_dir = tmp_path / "sim"
    args = cli.build_parser().parse_args(
        ["simulate", "--out", str(sim_dir), "--duration", "20", "--mode", "images", "--seed", "3",
         "--bag"])
    assert sim_cli.run(args) == 0
    runs = {}
    for name, source in (("asl", sim_dir), ("bag", sim_dir / "sim.bag")):
        out = tmp_path / name
        rc = cli.main(["run", str(source), "--gt", str(sim_dir / "groundtruth.csv"), "--init",
                       "gt", "--out", str(out)])
        assert rc == 0
        runs[name] = (json.loads((out / "metrics.json").read_text()),
                      np.loadtxt(out / "trajectory.txt"))
    metrics, asl = runs["asl"]
    print(f"\n[end to end, rendered 20 s] ATE {metrics['ate_rmse_m']:.4f} m, "
          f"{metrics['frames']} frames, seconds {metrics['seconds']}")
    assert metrics["frames"] == 401
    assert metrics["divergence_resets"] == 0
    assert metrics["ate_rmse_m"] < 0.1
    # the bag gives the same trajectory, frame for frame, over the whole recording
    bag = runs["bag"][1]
    assert bag.shape == asl.shape == (401, 8)
    assert np.array_equal(bag[:, 0], asl[:, 0])
    assert np.abs(bag - asl).max() < 1e-9
