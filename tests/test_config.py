"""Strict configuration loading: every error names the key and the file."""

import numpy as np
import pytest
import yaml

from msckf_jax.config import (
    config_to_dict,
    default_config_path,
    load_config,
    load_kalibr,
    save_config,
)
from msckf_jax.datasets import shipped
from msckf_jax.errors import ConfigError


def _write(tmp_path, data):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_euroc_config_holds_the_dataset_calibration(config):
    assert config.camera.intrinsics == (458.654, 457.296, 367.215, 248.375)
    assert config.camera.resolution == (752, 480)
    assert np.allclose(config.camera.p_bc, [-0.0216401454975, -0.064676986768, 0.00981073058949])
    assert config.noise.gyro_noise_density == 1.6968e-04
    assert config.noise.accel_bias_noise == 3.0e-03


def test_roundtrip(tmp_path, config):
    path = tmp_path / "c.yaml"
    save_config(config, path)
    assert load_config(path) == config


@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda d: d["noise"].update(gyro_noise_densty=1.0),
         "noise.gyro_noise_densty': unknown key (did you mean 'noise.gyro_noise_density'?)"),
        (lambda d: d["noise"].pop("tau_gyro"), "noise.tau_gyro': missing"),
        (lambda d: d["filter"].update(max_clones="ten"), "filter.max_clones': expected an integer"),
        (lambda d: d["noise"].update(pixel_noise=-1.0), "noise.pixel_noise must be a positive"),
        (lambda d: d["noise"].update(tau_accel=0), "noise.tau_accel must be a positive"),
        (lambda d: d["camera"].update(intrinsics=[1.0, 2.0]), "camera.intrinsics': expected 4"),
        (lambda d: d["camera"].update(distortion_model="fisheye"), "camera.distortion_model"),
        (lambda d: d.update(extra={}), "'extra': unknown key"),
        (lambda d: d["calibration"].update(time_offset_s=float("nan")),
         "calibration.time_offset_s must be finite"),
        (lambda d: d["calibration"].update(sigma_time_offset_s=0.0),
         "calibration.sigma_time_offset_s must be a positive"),
        (lambda d: d["dynamic_init"].pop("window_s"), "dynamic_init.window_s': missing"),
    ],
)
def test_bad_keys_are_named(tmp_path, config, edit, message):
    data = config_to_dict(config)
    edit(data)
    path = _write(tmp_path, data)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(path) in str(err.value)
    assert message in str(err.value)


def test_unreadable_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="nope.yaml: cannot read"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "x.yaml"
    bad.write_text("camera: [unclosed")
    with pytest.raises(ConfigError, match="x.yaml: not valid YAML"):
        load_config(bad)


def test_a_key_given_twice_is_named(tmp_path, config):
    """YAML itself keeps the last of two equal keys silently; the loader names the key and
    the line instead."""
    path = tmp_path / "twice.yaml"
    text = yaml.safe_dump(config_to_dict(config), sort_keys=False)
    path.write_text(text.replace("filter:\n", "filter:\n  max_clones: 12\n", 1))
    with pytest.raises(ConfigError, match=r"twice.yaml: not valid YAML.*'max_clones' given twice"):
        load_config(path)


def test_kalibr_time_shift_is_the_time_offset(tmp_path, config):
    """Kalibr's ``timeshift_cam_imu`` (t_imu = t_cam + shift) becomes
    ``calibration.time_offset_s``, the same convention."""
    text = shipped("calib", "kalibr_imucam_chain.yaml").read_text()
    chain = yaml.safe_load(text.split("\n", 1)[1])  # after the OpenCV "%YAML:1.0" line
    chain["cam0"]["timeshift_cam_imu"] = 0.0042
    path = tmp_path / "chain.yaml"
    path.write_text(yaml.safe_dump(chain))
    assert load_kalibr(path, base=config).calibration.time_offset_s == 0.0042


def test_kalibr_files_load(config):
    kalibr = load_kalibr(shipped("calib", "kalibr_imucam_chain.yaml"),
                         shipped("calib", "kalibr_imu_chain.yaml"), base=config)
    assert kalibr.camera == config.camera
    assert kalibr.noise == config.noise
    assert kalibr.imu.rate_hz == 200.0


def test_default_config_path_exists():
    assert default_config_path().is_file()
