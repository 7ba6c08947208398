"""Images -> frontend -> filter -> ATE on a rendered 20 s flight (`msckf-jax run`)."""

import json

from msckf_jax import cli
from msckf_jax.cli import simulate as sim_cli


def test_rendered_sequence_end_to_end(tmp_path, capsys):
    sim_dir = tmp_path / "sim"
    args = cli.build_parser().parse_args(
        ["simulate", "--out", str(sim_dir), "--duration", "20", "--mode", "images", "--seed", "3"])
    assert sim_cli.run(args) == 0
    out = tmp_path / "out"
    rc = cli.main(["run", str(sim_dir), "--gt", str(sim_dir / "groundtruth.csv"), "--init", "gt",
                   "--out", str(out)])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    print(f"\n[end to end, rendered 20 s] ATE {metrics['ate_rmse_m']:.4f} m, "
          f"{metrics['frames']} frames, seconds {metrics['seconds']}")
    assert metrics["frames"] == 401
    assert metrics["divergence_resets"] == 0
    assert metrics["ate_rmse_m"] < 0.1
