"""``msckf-jax sweep``: every task equals the single command on the same input and configuration,
a failing task is its row, a rerun keeps the finished rows; the sweep file is checked."""

import csv
import dataclasses

import numpy as np
import pytest

from msckf_jax.cli import main
from msckf_jax.config import save_config
from msckf_jax.datasets import DEMO_GT
from msckf_jax.datasets.tracks import write_tracks
from msckf_jax.errors import ConfigError
from msckf_jax.pipeline.replay import slice_tracks
from msckf_jax.pipeline.sweep import load_sweep, run_task


def _rows(path):
    with open(path, newline="") as f:
        return {r["task"]: r for r in csv.DictReader(f)}


def _trajectory(path):
    return np.loadtxt(path)


@pytest.fixture
def sweep_dir(tmp_path, v101_tracks, config):
    """An input (5 s of the real tracks in flight, with their ground truth), a broken one, and
    two configurations that differ in the pixel noise."""
    t0 = float(v101_tracks.frame_t[0])
    part = slice_tracks(v101_tracks, t0 + 10.0, t0 + 15.0)  # in flight
    write_tracks(tmp_path / "real.csv", part, part.meta)
    (tmp_path / "broken.csv").write_text("not,a,track,file\n1,2\n")
    save_config(config, tmp_path / "datasheet.yaml")
    noise = config.noise._replace(pixel_noise=1.5 * config.noise.pixel_noise)
    save_config(dataclasses.replace(config, noise=noise), tmp_path / "pixel15.yaml")
    (tmp_path / "sweep.yaml").write_text(
        f"inputs:\n"
        f"  - path: real.csv\n    gt: {DEMO_GT}\n"
        f"  - path: broken.csv\n"
        f"configs: [datasheet.yaml, pixel15.yaml]\n")
    return tmp_path


def _single(sweep_dir, tracks, gt, config, out) -> np.ndarray:
    """The ``replay`` command alone: its trajectory."""
    assert main(["replay", str(tracks), "--gt", str(gt), "--config",
                 str(sweep_dir / f"{config}.yaml"), "--out", str(out)]) == 0
    return _trajectory(out / "trajectory.txt")


def test_sweep_tasks_equal_single_runs_and_a_rerun_resumes(sweep_dir, capsys):
    """The single replays run first (in this process), so the sweep's workers find their
    programs in the test session's compilation cache."""
    singles = {config: _single(sweep_dir, sweep_dir / "real.csv", DEMO_GT, config,
                               sweep_dir / f"single_{config}")
               for config in ("datasheet", "pixel15")}
    out = sweep_dir / "out"
    assert main(["sweep", str(sweep_dir / "sweep.yaml"), "--out", str(out),
                 "--workers", "2"]) == 1  # the broken input's tasks failed
    rows = _rows(out / "results.csv")
    assert list(rows) == ["real__datasheet", "real__pixel15", "broken__datasheet",
                          "broken__pixel15"]
    for name in ("broken__datasheet", "broken__pixel15"):
        error = rows[name]["error"]
        assert error.startswith("InputError: ") and "broken.csv" in error
        assert (out / name / "error.log").is_file()
    assert "2 of 4 tasks failed" in capsys.readouterr().out
    assert (out / "results.md").read_text().count("\n") == 2 + 4
    for config, single in singles.items():
        task = _trajectory(out / f"real__{config}" / "trajectory.txt")
        assert task.shape == single.shape
        assert np.max(np.abs(task[:, 1:4] - single[:, 1:4])) < 1e-3
        row = rows[f"real__{config}"]
        assert row["error"] == "" and float(row["ate_rmse_m"]) < 0.1
        assert int(row["frames"]) == len(single) and row["resets"] == "0"
        assert float(row["rpe_rmse_m"]) > 0 and float(row["wall_s"]) > 0
    # the pixel noise changes the real run: the two configurations are different tasks
    assert np.max(np.abs(singles["datasheet"][:, 1:4] - singles["pixel15"][:, 1:4])) > 1e-5

    finished = (out / "real__datasheet" / "trajectory.txt").stat().st_mtime_ns
    assert main(["sweep", str(sweep_dir / "sweep.yaml"), "--out", str(out)]) == 1
    again = _rows(out / "results.csv")
    assert (out / "real__datasheet" / "trajectory.txt").stat().st_mtime_ns == finished
    for name, row in rows.items():
        if not row["error"]:
            assert again[name] == row  # kept, not rerun
    assert again["broken__pixel15"]["error"] == rows["broken__pixel15"]["error"]  # rerun


def test_simulated_task_is_the_replay_of_its_flight(tmp_path, config):
    """A simulated input's task (in this process): the flight written with its seed, replayed
    from its truth; the same seed writes the same flight, another seed another."""
    save_config(config, tmp_path / "c.yaml")
    (tmp_path / "sweep.yaml").write_text(
        "inputs:\n  - simulate: figure8\n    duration_s: 4.0\nconfigs: [c.yaml]\n"
        "seeds: [3, 4]\n")
    tasks = load_sweep(tmp_path / "sweep.yaml")
    rows = [run_task(t, tmp_path / "out") for t in tasks]
    assert [r["task"] for r in rows] == ["figure8__c__seed3", "figure8__c__seed4"]
    assert all(r["error"] == "" and float(r["ate_rmse_m"]) < 0.1 for r in rows)
    sim = tmp_path / "out" / "figure8__c__seed3"
    alone = _single(tmp_path, sim / "tracks.csv", sim / "groundtruth.csv", "c", tmp_path / "a")
    assert np.array_equal(_trajectory(sim / "trajectory.txt"), alone)
    assert int(rows[0]["frames"]) == len(alone)
    other = (tmp_path / "out" / "figure8__c__seed4" / "tracks.csv").read_bytes()
    assert other != (sim / "tracks.csv").read_bytes()
    run_task(tasks[0], tmp_path / "again")
    assert (tmp_path / "again" / tasks[0].name / "tracks.csv").read_bytes() == \
        (sim / "tracks.csv").read_bytes()


@pytest.mark.parametrize("text, message", [
    ("inputs:\n  - pth: a.csv\nconfigs: [c.yaml]\n",
     "key 'inputs[0].pth': unknown key (did you mean 'inputs[0].path'?)"),
    ("inputs:\n  - path: a.csv\n    simulate: figure8\nconfigs: [c.yaml]\n",
     "exactly one of 'path' and 'simulate'"),
    ("inputs:\n  - path: missing.csv\nconfigs: [c.yaml]\n", "no such file or folder: missing.csv"),
    ("inputs:\n  - path: a.csv\nconfigs: [nothere.yaml]\n", "configs[0]: no such file"),
    ("inputs:\n  - path: a.csv\n    init: ground\nconfigs: [c.yaml]\n", "init 'ground'"),
    ("inputs:\n  - path: a.csv\n  - path: sub/a.csv\nconfigs: [c.yaml]\n", "two tasks named a__c"),
    ("inputs:\n  - path: a.csv\nconfigs: [c.yaml]\nseeds: [0]\nseeds: [1]\n", "given twice"),
])
def test_sweep_file_errors_name_the_file_and_the_key(tmp_path, text, message):
    for name in ("a.csv", "c.yaml", "sub/a.csv"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text("")
    (tmp_path / "sweep.yaml").write_text(text)
    with pytest.raises(ConfigError, match="sweep.yaml") as err:
        load_sweep(tmp_path / "sweep.yaml")
    assert message in str(err.value)


def test_sweep_file_tasks_and_paths(tmp_path):
    """Tasks in file order, paths relative to the sweep file, one task per seed for simulated
    inputs only, the command's default --init."""
    for name in ("data/a.csv", "cfg/x.yaml", "cfg/y.yaml"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text("")
    (tmp_path / "sweep.yaml").write_text(
        "inputs:\n  - path: data/a.csv\n    init: static\n  - simulate: circle\n"
        "    name: ring\nconfigs: [cfg/x.yaml, cfg/y.yaml]\nseeds: [1, 2]\n")
    tasks = load_sweep(tmp_path / "sweep.yaml")
    assert [t.name for t in tasks] == ["a__x", "a__y", "ring__x__seed1", "ring__x__seed2",
                                       "ring__y__seed1", "ring__y__seed2"]
    assert tasks[0].path == str((tmp_path / "data/a.csv").resolve()) and tasks[0].init == "static"
    assert tasks[0].seed is None and tasks[2].seed == 1 and tasks[2].simulate == "circle"
    assert tasks[3].config == str((tmp_path / "cfg/x.yaml").resolve())
