"""``msckf-jax run`` on real EuRoC images (ASL folder and ROS1 bag) and on bad input."""

import json
import os
import shutil
import subprocess
import sys
import threading

import cv2
import numpy as np
import pytest
import yaml

from msckf_jax import cli
from msckf_jax.config import config_to_dict, load_config
from msckf_jax.core.state import nav_state
from msckf_jax.datasets import shipped
from msckf_jax.datasets.bags import write_ros1_bag
from msckf_jax.datasets.euroc import EurocSequence
from msckf_jax.errors import NotInitializedError
from msckf_jax.pipeline import runs
from msckf_jax.pipeline.online import Divergence, divergence

MICRO = shipped("euroc_v1_01_micro")


@pytest.fixture()
def asl(tmp_path):
    """A writable copy of the shipped real EuRoC excerpt (12 still frames, 4.4 s of IMU)."""
    root = tmp_path / "asl"
    shutil.copytree(MICRO, root)
    return root


def _run(dataset, out, *extra):
    return cli.main(["run", str(dataset), "--out", str(out), *extra])


def _imu_rows(root):
    path = root / "mav0" / "imu0" / "data.csv"
    lines = path.read_text().splitlines()
    return path, lines[0], lines[1:]


def test_run_asl_and_bag_agree(asl, tmp_path, config, capsys):
    assert _run(asl, tmp_path / "a") == 0
    bag = write_ros1_bag(tmp_path / "micro.bag", EurocSequence(asl), config.topics)
    assert _run(bag, tmp_path / "b") == 0
    a = np.loadtxt(tmp_path / "a" / "trajectory.txt")
    b = np.loadtxt(tmp_path / "b" / "trajectory.txt")
    assert a.shape == b.shape and len(a) >= 5
    assert np.allclose(a, b, atol=1e-9)
    assert np.all(np.isfinite(a))
    # a still camera stays put (static start, zero-velocity updates)
    assert np.linalg.norm(a[:, 1:4] - a[0, 1:4], axis=1).max() < 0.02
    metrics = json.loads((tmp_path / "a" / "metrics.json").read_text())
    assert set(metrics["seconds"]) == {"reading", "frontend", "backend"}
    assert 100 < metrics["peak_memory_mb"] < 24 * 1024  # MiB: jax alone holds over 100
    assert metrics["init_method"] == "static"  # --init auto on a still start
    # the extrinsic, not estimated, is written as configured with std 0; the clock offset,
    # estimated by default, is not observable from a still camera: its prior value and std
    calib = yaml.safe_load((tmp_path / "a" / "calibration.yaml").read_text())
    np.testing.assert_allclose(calib["T_body_cam"], config.camera.T_body_cam, atol=1e-12)
    assert calib["sigma_rotation_deg"] == [0.0, 0.0, 0.0]
    assert calib["time_offset_s"] == pytest.approx(config.calibration.time_offset_s, abs=1e-5)
    assert calib["sigma_time_offset_s"] == pytest.approx(config.calibration.sigma_time_offset_s,
                                                         rel=0.05)
    assert (tmp_path / "a" / "trajectory.png").stat().st_size > 10_000
    assert "trajectory.png" in capsys.readouterr().out


def _expect_error(capsys, rc, *fragments):
    err = capsys.readouterr().err
    assert rc == 2
    errors = [line for line in err.splitlines() if line.startswith("msckf-jax: error:")]
    assert len(errors) == 1 and "Traceback" not in err
    for fragment in fragments:
        assert fragment in errors[0]


def test_missing_mav0(tmp_path, capsys):
    _expect_error(capsys, _run(tmp_path, tmp_path / "o"), str(tmp_path), "no mav0/")


def test_missing_camera_index(asl, tmp_path, capsys):
    (asl / "mav0" / "cam0" / "data.csv").unlink()
    _expect_error(capsys, _run(asl, tmp_path / "o"), "cam0/data.csv: no such file")


def test_missing_bag_topic(asl, tmp_path, config, capsys):
    bag = write_ros1_bag(tmp_path / "micro.bag", EurocSequence(asl), config.topics)
    data = config_to_dict(config)
    data["topics"]["image"] = "/cam1/image_raw"
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(data))
    _expect_error(capsys, _run(bag, tmp_path / "o", "--config", str(cfg)), "/cam1/image_raw",
                  "/cam0/image_raw")


def test_wrong_image_size(asl, tmp_path, config, capsys):
    data = config_to_dict(config)
    data["camera"]["resolution"] = [640, 480]
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump(data))
    assert load_config(cfg).camera.resolution == (640, 480)
    _expect_error(capsys, _run(asl, tmp_path / "o", "--config", str(cfg)), ".png: image is 752x480",
                  "640x480")


@pytest.mark.parametrize("edit,fragment", [
    (lambda rows: rows.__setitem__(100, rows[100].replace(rows[100].split(",")[4], "nan", 1)),
     "IMU sample 100"),
    (lambda rows: rows.__setitem__(50, rows[49]), "IMU timestamp duplicated at sample 50"),
    (lambda rows: rows.__setitem__(60, rows[70]), "IMU timestamp out of order"),
])
def test_bad_imu(asl, tmp_path, capsys, edit, fragment):
    path, header, rows = _imu_rows(asl)
    edit(rows)
    path.write_text("\n".join([header, *rows]) + "\n")
    _expect_error(capsys, _run(asl, tmp_path / "o"), str(asl), fragment)


@pytest.mark.parametrize("cut,warning,frames,restarts,drift_m", [
    (slice(500, 541), "IMU gap of 0.210 s after t = 1403715275.757 s: propagated across it", 7, 0,
     0.1),
    (slice(560, 801), "IMU gap of 1.210 s after t = 1403715276.057 s: propagated across it", 7, 0,
     0.3),
    (slice(560, 801), "over imu.max_bridge_s = 1.0 s: the filter restarts after it", 3, 1, 0.1),
    (slice(0, 80), "1 frames before the first IMU sample (t = 1403715273.662 s) skipped", 6, 0,
     0.1),
])
def test_imu_gaps_are_bridged_or_restart_the_filter(asl, tmp_path, capsys, config, cut, warning,
                                                    frames, restarts, drift_m):
    """A 0.21 s gap and a 1.21 s one are propagated across (`imu.max_bridge_s` 6 s), the 1.21 s
    one restarts the filter after it with `imu.max_bridge_s` 1 s (the four frames inside it
    are skipped), images before the first IMU sample are skipped: the run goes on in each
    case, the still camera stays within ``drift_m``. (12 frames 0.4 s apart; static
    initialization takes the first 2 s.) Bridged, the 1.21 s gap's unknown motion
    (`imu.gap_accel_density`) is held by three frames only: measured 0.21 m of drift, where
    a rendered hovering flight at 20 Hz with a 1.5 s dropout stays at 0.0038 m of ATE (as
    without it; restarting after the gap instead: 17.4 m)."""
    path, header, rows = _imu_rows(asl)
    del rows[cut]
    path.write_text("\n".join([header, *rows]) + "\n")
    extra = []
    if restarts:
        data = config_to_dict(config)
        data["imu"]["max_bridge_s"] = 1.0
        (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(data))
        extra = ["--config", str(tmp_path / "cfg.yaml")]
    assert _run(asl, tmp_path / "o", *extra) == 0
    assert warning in capsys.readouterr().err
    metrics = json.loads((tmp_path / "o" / "metrics.json").read_text())
    traj = np.loadtxt(tmp_path / "o" / "trajectory.txt")
    assert metrics["frames"] == len(traj) == frames and metrics["imu_gap_restarts"] == restarts
    assert np.all(np.isfinite(traj)) and np.linalg.norm(traj[:, 1:4], axis=1).max() < drift_m


def test_dropped_and_black_frames_coast(asl, tmp_path, capsys):
    """Frames missing from the index, and black frames: the filter coasts, no NaN."""
    index = asl / "mav0" / "cam0" / "data.csv"
    lines = index.read_text().splitlines()
    index.write_text("\n".join(lines[:8] + lines[9:]) + "\n")  # drop one frame
    for line in lines[-3:]:
        name = line.split(",")[1]
        cv2.imwrite(str(asl / "mav0" / "cam0" / "data" / name), np.zeros((480, 752), np.uint8))
    assert _run(asl, tmp_path / "o") == 0
    assert "dropped frames" in capsys.readouterr().err
    traj = np.loadtxt(tmp_path / "o" / "trajectory.txt")
    metrics = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert np.all(np.isfinite(traj))
    assert metrics["featureless_frames"] == 3
    assert len(traj) == metrics["frames"]


def test_unreadable_image_mid_run_keeps_trajectory(asl, tmp_path, capsys):
    """An error part-way names the file; the poses before it are already on disk."""
    lines = (asl / "mav0" / "cam0" / "data.csv").read_text().splitlines()
    broken = asl / "mav0" / "cam0" / "data" / lines[-2].split(",")[1]
    broken.write_bytes(broken.read_bytes()[:200])
    _expect_error(capsys, _run(asl, tmp_path / "o"), str(broken))
    traj = np.loadtxt(tmp_path / "o" / "trajectory.txt")
    assert len(traj) >= 4 and np.all(np.isfinite(traj))


def test_not_still_for_static_init(asl, tmp_path, capsys):
    path, header, rows = _imu_rows(asl)
    rng = np.random.default_rng(0)
    shaken = []
    for row in rows:
        v = row.split(",")
        v[1:4] = [f"{float(x) + rng.normal() * 0.5}" for x in v[1:4]]
        shaken.append(",".join(v))
    path.write_text("\n".join([header, *shaken]) + "\n")
    _expect_error(capsys, _run(asl, tmp_path / "o"), "not still")


def test_a_failed_start_leaves_no_reader_running(asl, tmp_path, capsys, monkeypatch):
    """A start that fails after the images were read ahead (a dynamic start's look-ahead) ends
    in the one-line error with the reader thread stopped: one left inside OpenCV while the
    process exits aborted it (exit code 134 instead of 2)."""
    def failing_start(init, imu, t_first, gt, gt_source, config, features=None, frame_t=None):
        features(0)
        raise NotInitializedError("dynamic initialization: refused")

    monkeypatch.setattr(runs, "start_state", failing_start)
    _expect_error(capsys, _run(asl, tmp_path / "o"), "refused")
    assert not [t for t in threading.enumerate() if t.name == "msckf-jax-reader"]


def test_divergence_detection(config):
    fcfg = config.filter
    nav = nav_state(0.0, [1.0, 0, 0, 0], [0, 0, 0], [0, 0, 0])
    P = np.eye(15) * 1e-4
    assert divergence(nav, P, 0, fcfg) is None
    nan = divergence(nav._replace(p_n=np.array([np.nan, 0, 0])), P, 0, fcfg)
    assert nan == (Divergence.NON_FINITE, "non-finite state")
    assert nan.kind.restart_from_previous_frame
    P_big = P.copy()
    P_big[6, 6] = (2 * fcfg.divergence_max_sigma) ** 2
    big = divergence(nav, P_big, 0, fcfg)
    assert big.kind is Divergence.POSITION_SIGMA and "position std" in big.message
    assert not big.kind.restart_from_previous_frame
    gated = divergence(nav, P, fcfg.divergence_gated_frames, fcfg)
    assert gated.kind is Divergence.ALL_GATED and "rejected every feature" in gated.message


def test_second_run_compiles_nothing(asl, tmp_path):
    """With the persistent compilation cache (the default), a second ``msckf-jax run`` of the
    same input, in a new process, adds no compiled program to the cache, traces none of the
    filter's functions (their stored programs are used), loads hardly any other program (the
    host builds its arrays with no JAX operation: each would be a program, about 1.5 MB
    loaded) and gives the same trajectory."""
    cache = tmp_path / "cache"
    env = {**os.environ, "MSCKF_JAX_CACHE_DIR": str(cache), "JAX_LOG_COMPILES": "1"}

    def run(out):
        done = subprocess.run([sys.executable, "-m", "msckf_jax", "run", str(asl), "--out",
                               str(out)], check=True, env=env, capture_output=True, text=True)
        return sorted(p.name for p in cache.rglob("*") if p.is_file()), done.stderr

    first, log = run(tmp_path / "a")
    assert len(first) >= 3  # frame, frame_output, the start's helpers
    stored = {name.split("-")[0] for name in first if name.endswith(".bin")}
    assert {"frame", "frame_output"} <= stored
    assert "Finished tracing frame" in log
    second, log = run(tmp_path / "b")
    assert second == first
    for name in stored:
        assert f"Finished tracing {name} " not in log
    loaded = log.count("Persistent compilation cache hit")
    programs = sum(name.endswith(".bin") for name in first)  # one per stored signature
    assert programs <= loaded <= programs + 3  # + the XLA option probe and two start-up helpers
    assert (tmp_path / "a" / "trajectory.txt").read_text() == (
        tmp_path / "b" / "trajectory.txt").read_text()
