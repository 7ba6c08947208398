"""Configuration: static settings as frozen dataclasses, tunable noise as a pytree.

`load_config` reads the project's YAML format strictly: every key of every section must be
present and spelt right, with the right type, and every noise parameter positive; an error
names the file and the dotted key. `load_kalibr` takes the camera and IMU from Kalibr
``imucam`` / ``imu`` chain files instead. The jitted filter sees `Config` as a static argument
except `Config.noise`, a `NoiseParams` pytree of positive leaves that optax may tune.
"""

import dataclasses
import difflib
import math
import types
import typing
from pathlib import Path
from typing import NamedTuple

import numpy as np
import yaml

from msckf_jax.errors import ConfigError

GATES = ("hard", "huber")  # the values of filter.gate


class NoiseParams(NamedTuple):
    """Tunable noise model (every leaf > 0). Densities are continuous-time, per axis."""

    gyro_noise_density: float  # rad/s/sqrt(Hz), white noise on the rate
    accel_noise_density: float  # m/s^2/sqrt(Hz), white noise on the specific force
    gyro_drift_noise: float  # rad/s^2/sqrt(Hz), driving noise of the Markov gyro drift
    accel_bias_noise: float  # m/s^3/sqrt(Hz), driving noise of the Markov accel bias
    tau_gyro: float  # s, correlation time of the gyro drift (eq 8)
    tau_accel: float  # s, correlation time of the accel bias (eq 8)
    pixel_noise: float  # px, std of a feature measurement
    tau_pixel: float  # frames, correlation length of a track's pixel error: two observations
    #                   of a track (or landmark) d frames apart correlate by exp(-d / tau_pixel)
    init_sigma_attitude: float  # rad, initial std of roll/pitch/yaw error
    init_sigma_velocity: float  # m/s
    init_sigma_position: float  # m
    init_sigma_gyro_drift: float  # rad/s
    init_sigma_accel_bias: float  # m/s^2
    zupt_sigma_velocity: float  # m/s, std of the zero-velocity pseudo-measurement


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Monocular camera: pinhole intrinsics, lens distortion, extrinsic to the body (IMU)."""

    model: str  # "pinhole"
    distortion_model: str  # "radtan" or "equidistant"
    intrinsics: tuple[float, float, float, float]  # fu, fv, cu, cv in px
    distortion_coeffs: tuple[float, float, float, float]  # radtan k1 k2 p1 p2 / equi k1..k4
    resolution: tuple[int, int]  # width, height in px
    T_body_cam: tuple[tuple[float, float, float, float], ...]  # 4x4, camera -> body

    def __post_init__(self):
        if self.model != "pinhole":
            raise ValueError(f"camera.model must be 'pinhole', got {self.model!r}")
        if self.distortion_model not in ("radtan", "equidistant"):
            raise ValueError(
                f"camera.distortion_model must be 'radtan' or 'equidistant', "
                f"got {self.distortion_model!r}"
            )
        T = np.asarray(self.T_body_cam, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"camera.T_body_cam must be 4x4, got shape {T.shape}")
        R = T[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("camera.T_body_cam: its rotation block is not a rotation matrix")

    @property
    def R_bc(self) -> np.ndarray:
        """Rotation camera -> body."""
        return np.asarray(self.T_body_cam, dtype=float)[:3, :3]

    @property
    def p_bc(self) -> np.ndarray:
        """Camera origin in the body frame (m)."""
        return np.asarray(self.T_body_cam, dtype=float)[:3, 3]


@dataclasses.dataclass(frozen=True)
class ImuConfig:
    """IMU stream properties."""

    rate_hz: float  # nominal sample rate
    gravity: float  # m/s^2, magnitude of g_n = [0, 0, -gravity]
    max_gap_s: float  # s, a longer gap between two IMU samples is bridged with a warning
    max_bridge_s: float  # s, a longer gap is not bridged: the filter restarts after it
    gap_gyro_density: float = 0.3  # rad/s/sqrt(Hz), noise of the rate interpolated across a
    #   bridged gap (the unknown motion inside it), in place of the gyro's noise
    gap_accel_density: float = 1.5  # m/s^2/sqrt(Hz), the same for the specific force


@dataclasses.dataclass(frozen=True)
class TopicsConfig:
    """ROS topics read from bags."""

    imu: str  # sensor_msgs/Imu
    image: str  # sensor_msgs/Image or sensor_msgs/CompressedImage


@dataclasses.dataclass(frozen=True)
class StaticInitConfig:
    """Static initialization from a still interval."""

    duration_s: float  # s, length of the still interval averaged
    max_gyro_std: float  # rad/s, per-axis std of 0.1 s means above which it is not still
    max_accel_std: float  # m/s^2, per-axis std of 0.1 s means above which it is not still
    max_disparity_px: float  # px, median feature displacement over the interval above which
    #                          the camera moved (a slow, steady motion the IMU cannot tell)


@dataclasses.dataclass(frozen=True)
class DynamicInitConfig:
    """Initialization in motion (`msckf_jax.pipeline.dynamic_init`)."""

    window_s: float  # s of frames and IMU the linear solution uses (and is accepted on)
    refine_window_s: float  # s, an accepted solution is then refined over this long a window
    min_features: int  # features tracked over 3 frames or more in the window
    min_accel_std: float  # m/s^2, smallest spread of the specific force (excitation)
    max_gravity_error: float  # largest relative error of the unconstrained gravity solved
    refine_iterations: int  # Gauss-Newton steps on the reprojection errors after it
    max_velocity_sigma: float  # m/s, largest velocity std of an accepted solution
    max_tilt_sigma_deg: float  # deg, largest roll/pitch std of an accepted solution
    max_delay_s: float  # s, windows are tried from the first frame up to this much later


@dataclasses.dataclass(frozen=True)
class CalibrationConfig:
    """Camera-IMU calibration: the clock offset and which parts the filter estimates online.

    ``time_offset_s`` is the convention ``t_imu = t_cam + time_offset_s``: an image stamped
    ``t_cam`` was taken at IMU time ``t_cam + time_offset_s``. Online, the extrinsic (rotation
    and translation of ``camera.T_body_cam``) and the offset are error states with the prior
    sigmas below; switched off they keep their configured values.
    """

    extrinsics: bool  # estimate camera.T_body_cam online
    time_offset: bool  # estimate time_offset_s online
    time_offset_s: float  # s, t_imu = t_cam + time_offset_s (prior value when estimated)
    sigma_rotation_deg: float  # deg, prior std of each axis of the extrinsic rotation
    sigma_translation_m: float  # m, prior std of each axis of the extrinsic translation
    sigma_time_offset_s: float  # s, prior std of the time offset
    fej_hold: float = 0.2  # first-estimate Jacobians held off (taken at the estimates) while
    #   every axis of the extrinsic rotation, or the offset, has a sigma over this fraction of
    #   its prior (the parts estimated; 0: never held)

    def __post_init__(self):
        for name in ("sigma_rotation_deg", "sigma_translation_m", "sigma_time_offset_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"calibration.{name} must be a positive finite number, "
                                 f"got {value}")
        if not math.isfinite(self.time_offset_s):
            raise ValueError("calibration.time_offset_s must be finite")
        if not (math.isfinite(self.fej_hold) and self.fej_hold >= 0):
            raise ValueError(f"calibration.fej_hold must be a finite number >= 0, got "
                             f"{self.fej_hold}")

    def prior_sigma(self) -> np.ndarray:
        """(7,) prior std of the calibration error state ``[theta_bc (rad), dp_bc (m), dtd
        (s)]``; 0 where a part is not estimated."""
        rot = math.radians(self.sigma_rotation_deg) if self.extrinsics else 0.0
        pos = self.sigma_translation_m if self.extrinsics else 0.0
        td = self.sigma_time_offset_s if self.time_offset else 0.0
        return np.array([rot] * 3 + [pos] * 3 + [td])

    def fej_hold_sigma(self) -> np.ndarray:
        """(7,) the calibration sigmas above which first estimates are held
        (`held_first_estimates`): ``fej_hold`` times the prior of the extrinsic rotation and
        the offset where estimated; inf elsewhere (the translation settles slowly, along its
        least excited axis not at all, and is not waited for)."""
        hold = self.fej_hold * self.prior_sigma()
        hold[3:6] = 0.0
        return np.where(hold > 0, hold, np.inf)


@dataclasses.dataclass(frozen=True)
class FilterConfig:
    """Static capacities (array shapes under jit) and switches."""

    max_clones: int  # N_max, camera clones in the window
    max_features: int  # F_max, feature tracks per frame
    max_imu_per_frame: int  # IMU intervals between two frames (padding capacity)
    max_update_features: int  # K, features in one MSCKF update (its rows, 8 at a time)
    gn_iterations: int  # Gauss-Newton iterations of the inverse-depth triangulation
    min_depth: float  # m, nearest accepted feature depth in any observing camera
    max_depth: float  # m, farthest accepted feature depth
    min_parallax_deg: float  # deg, smallest accepted angle between two observing rays
    max_reprojection_px: float  # px, largest reprojection error of a triangulated observation
    fej: bool  # first-estimate Jacobians (transition and measurement), for consistency
    gate: str  # beyond the 95 % chi-square quantile an MSCKF feature or zero-velocity update
    #            is "hard": rejected, or "huber": down-weighted (noise x sqrt(NIS / quantile));
    #            landmark observations are always gated hard
    max_slam_features: int  # L_max, landmarks kept in the state (SLAM features); 0: none
    correlated_tracks: bool  # a track's pixel error correlated over noise.tau_pixel frames;
    #                          false: white, and noise.tau_pixel unused
    zupt_max_disparity_px: float  # px, median feature motion below which a frame may be still
    zupt_window_s: float  # s, IMU samples before a frame that the zero-motion test averages
    zupt_noise_multiplier: float  # IMU noise densities times this in the zero-motion test
    divergence_max_sigma: float  # m, position std beyond which the filter has diverged
    divergence_gated_frames: int  # frames in a row with every candidate gated: diverged


@dataclasses.dataclass(frozen=True)
class Config:
    """The whole configuration. Hashable except `noise`, which is the tunable pytree."""

    camera: CameraConfig
    imu: ImuConfig
    topics: TopicsConfig
    static_init: StaticInitConfig
    dynamic_init: DynamicInitConfig
    calibration: CalibrationConfig
    filter: FilterConfig
    noise: NoiseParams

    def __post_init__(self):
        for name, value in self.noise._asdict().items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"noise.{name} must be a positive finite number, got {value}")
        if self.filter.max_clones < 2:
            raise ValueError("filter.max_clones must be at least 2")
        if self.filter.max_slam_features < 0:
            raise ValueError("filter.max_slam_features must be 0 or more")
        if self.filter.gate not in GATES:
            raise ValueError(f"filter.gate must be one of {', '.join(GATES)}, got "
                             f"{self.filter.gate!r}")


def with_filter(config: Config, **changes) -> Config:
    """``config`` with the ``filter:`` settings ``changes`` (e.g. ``max_slam_features=0``)."""
    return dataclasses.replace(config, filter=dataclasses.replace(config.filter, **changes))


def with_calibration(config: Config, **changes) -> Config:
    """``config`` with the ``calibration:`` settings ``changes``."""
    return dataclasses.replace(config, calibration=dataclasses.replace(config.calibration,
                                                                       **changes))


class _StrictLoader(yaml.SafeLoader):
    """YAML loader that refuses a key given twice in one mapping (YAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key '{key}' given twice", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


def _read_yaml(path: Path) -> dict:
    """YAML mapping of a file; tolerates the OpenCV/Kalibr ``%YAML:1.0`` first line."""
    try:
        text = path.read_text()
    except OSError as err:
        raise ConfigError(f"{path}: cannot read: {err.strerror}") from None
    if text.startswith("%YAML:"):
        text = text.split("\n", 1)[1] if "\n" in text else ""
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data


def _convert(hint, value, where: str):
    """``value`` converted to the type ``hint``; raises TypeError naming nothing (caller does)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):  # ``X | None``: absent or null is None
        if value is None:
            return None
        return _convert(next(a for a in typing.get_args(hint) if a is not type(None)), value,
                        where)
    if dataclasses.is_dataclass(hint) or (isinstance(hint, type) and issubclass(hint, tuple)
                                          and hasattr(hint, "_fields")):
        return _build(hint, value, where)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise TypeError(f"expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise TypeError(f"expected {len(args)} entries, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"expected a number, got {type(value).__name__}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f"expected an integer, got {type(value).__name__}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise TypeError(f"expected a string, got {type(value).__name__}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise TypeError(f"expected true or false, got {type(value).__name__}")
        return value
    raise TypeError(f"unsupported type {hint}")


class _KeyError(Exception):
    """Internal: a schema violation at a dotted key."""

    def __init__(self, key: str, message: str):
        super().__init__(f"key '{key}': {message}")
        self.key = key


def _build(cls, data, where: str):
    """Instance of the dataclass or NamedTuple ``cls`` from a mapping, strictly."""
    if not isinstance(data, dict):
        raise _KeyError(where or "<top>", f"expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = list(hints) if not dataclasses.is_dataclass(cls) else [
        f.name for f in dataclasses.fields(cls)]
    prefix = f"{where}." if where else ""
    for key in data:
        if key not in hints:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f" (did you mean '{prefix}{close[0]}'?)" if close else ""
            raise _KeyError(f"{prefix}{key}", f"unknown key{hint}")
    values = {}
    optional = {f.name for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING
                } if dataclasses.is_dataclass(cls) else set()
    for name in names:
        if name not in data:
            if name in optional:
                continue
            raise _KeyError(f"{prefix}{name}", "missing")
        try:
            values[name] = _convert(hints[name], data[name], f"{prefix}{name}")
        except TypeError as err:
            raise _KeyError(f"{prefix}{name}", str(err)) from None
    try:
        return cls(**values)
    except ValueError as err:
        raise _KeyError(where or "<top>", str(err)) from None


def config_from_dict(data: dict, source: str = "<dict>") -> Config:
    """Strictly validated `Config` from a nested mapping; errors name ``source`` and the key."""
    try:
        return _build(Config, data, "")
    except _KeyError as err:
        raise ConfigError(f"{source}: {err}") from None


def config_to_dict(config: Config) -> dict:
    """Nested plain mapping of a `Config`, the inverse of `config_from_dict`."""

    def plain(x):
        if dataclasses.is_dataclass(x):
            return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
        if isinstance(x, tuple) and hasattr(x, "_fields"):
            return {k: plain(v) for k, v in x._asdict().items()}
        if isinstance(x, tuple):
            return [plain(v) for v in x]
        return float(x) if isinstance(x, (float, np.floating)) else x

    return plain(config)


def load_strict(cls, path):
    """An instance of the dataclass ``cls`` from the YAML file ``path``, checked as strictly as
    `load_config` (dataclass fields with a default may be left out, ``X | None`` ones may be
    null); an unknown, repeated, missing or mistyped key is a `ConfigError` naming the file and
    the key."""
    path = Path(path)
    try:
        return _build(cls, _read_yaml(path), "")
    except _KeyError as err:
        raise ConfigError(f"{path}: {err}") from None


def load_config(path) -> Config:
    """`Config` from the project's YAML file at ``path`` (strict schema)."""
    return load_strict(Config, path)


def save_config(config: Config, path) -> None:
    """Write ``config`` as YAML that `load_config` reads back."""
    Path(path).write_text(yaml.safe_dump(config_to_dict(config), sort_keys=False))


def default_config_path() -> Path:
    """The shipped EuRoC configuration."""
    return Path(__file__).parent / "configs" / "euroc.yaml"


def _kalibr_get(data: dict, key: str, path: Path, section: str):
    if key not in data:
        raise ConfigError(f"{path}: key '{section}.{key}': missing")
    return data[key]


def load_kalibr(imucam_path, imu_path=None, base: Config | None = None) -> Config:
    """`Config` with camera (and IMU noise) from Kalibr chain files, the rest from ``base``.

    ``imucam_path``: a Kalibr camchain-imucam yaml; its ``cam0`` is used (``T_imu_cam`` is
    camera -> IMU; ``timeshift_cam_imu``, where present, becomes
    ``calibration.time_offset_s``). ``imu_path``: a Kalibr imu yaml whose ``imu0`` gives the
    white-noise densities and random walks (taken as the Markov driving noises) and the rate.
    """
    base = base if base is not None else load_config(default_config_path())
    imucam_path = Path(imucam_path)
    cam = _read_yaml(imucam_path).get("cam0")
    if not isinstance(cam, dict):
        raise ConfigError(f"{imucam_path}: key 'cam0': missing")
    model = _kalibr_get(cam, "distortion_model", imucam_path, "cam0")
    model = {"radtan": "radtan", "equidistant": "equidistant", "equi": "equidistant"}.get(model)
    if model is None:
        raise ConfigError(f"{imucam_path}: key 'cam0.distortion_model': unsupported model")
    fields = {
        "model": _kalibr_get(cam, "camera_model", imucam_path, "cam0"),
        "distortion_model": model,
        "intrinsics": _kalibr_get(cam, "intrinsics", imucam_path, "cam0"),
        "distortion_coeffs": _kalibr_get(cam, "distortion_coeffs", imucam_path, "cam0"),
        "resolution": _kalibr_get(cam, "resolution", imucam_path, "cam0"),
        "T_body_cam": _kalibr_get(cam, "T_imu_cam", imucam_path, "cam0"),
    }
    data = config_to_dict(base)
    data["camera"] = fields
    if "timeshift_cam_imu" in cam:  # Kalibr's t_imu = t_cam + shift, our convention
        data["calibration"]["time_offset_s"] = cam["timeshift_cam_imu"]
    if imu_path is not None:
        imu_path = Path(imu_path)
        imu = _read_yaml(imu_path).get("imu0")
        if not isinstance(imu, dict):
            raise ConfigError(f"{imu_path}: key 'imu0': missing")
        for ours, theirs in [
            ("gyro_noise_density", "gyroscope_noise_density"),
            ("accel_noise_density", "accelerometer_noise_density"),
            ("gyro_drift_noise", "gyroscope_random_walk"),
            ("accel_bias_noise", "accelerometer_random_walk"),
        ]:
            data["noise"][ours] = _kalibr_get(imu, theirs, imu_path, "imu0")
        data["imu"]["rate_hz"] = _kalibr_get(imu, "update_rate", imu_path, "imu0")
    return config_from_dict(data, str(imucam_path if imu_path is None else imu_path))
