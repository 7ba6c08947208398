"""msckf_jax: a differentiable, functional MSCKF for monocular visual-inertial odometry.

The public API is importable from here (``from msckf_jax import make_filter, replay``). Names
load on first use, so ``import msckf_jax`` (or the jitted core alone) pulls in neither OpenCV
nor rosbags, evo or matplotlib. The packages, and which way their imports run:
``cli -> pipeline -> sim -> {frontend, datasets} -> core -> config -> errors``.
"""

import importlib
import os

# OpenBLAS on one thread unless the user says otherwise: XLA's CPU factorizations call
# scipy's OpenBLAS (loaded on their first use, so this reaches it), and at the filter's sizes
# its worker thread only spins, on the core the frontend needs (measured on a 2-core CPU:
# a whole 60 s run took 40 % less CPU and 22 % less wall time).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

_API = {
    "msckf_jax.errors": ("InputError", "ConfigError", "NotInitializedError", "NotStillError"),
    "msckf_jax.config": ("Config", "NoiseParams", "load_config", "save_config",
                         "default_config_path", "load_kalibr", "config_from_dict",
                         "config_to_dict", "with_filter", "with_calibration"),
    "msckf_jax.core.filter": ("Filter", "make_filter"),
    "msckf_jax.core.state": ("FilterState", "NavState", "nav_state", "ImuChunk", "FramePlan",
                             "FrameReport", "Calibration"),
    "msckf_jax.core.camera": ("Camera", "camera_from_config"),
    "msckf_jax.datasets": ("shipped", "DEMO_TRACKS", "DEMO_GT"),
    "msckf_jax.datasets.tracks": ("TrackSequence", "load_tracks", "write_tracks"),
    "msckf_jax.datasets.groundtruth": ("GroundTruth", "load_groundtruth", "poses"),
    "msckf_jax.datasets.euroc": ("EurocSequence",),
    "msckf_jax.datasets.bags": ("BagSequence",),
    "msckf_jax.datasets.tum": ("write_tum",),
    "msckf_jax.pipeline.initialization": ("static_initialize", "nav_state_at", "start_state",
                                          "Start"),
    "msckf_jax.pipeline.dynamic_init": ("DynamicInit", "dynamic_initialize"),
    "msckf_jax.pipeline.planning": ("frames_by_index",),
    "msckf_jax.pipeline.online": ("RunResult", "run_frames", "run_tracks"),
    "msckf_jax.pipeline.replay": ("PaddedSequence", "ReplayResult", "prepare", "replay",
                                  "replay_batch", "slice_tracks", "stack"),
    "msckf_jax.pipeline.tuning": ("LossData", "loss_data", "loss_function", "tune",
                                  "tune_tracks", "SENSOR_NOISE", "prepared", "replay_ate",
                                  "scaled", "log_distance"),
    "msckf_jax.pipeline.evaluation": ("Evaluation", "evaluate", "evaluate_files", "ate_rmse",
                                      "format_report"),
    "msckf_jax.pipeline.consistency": ("MonteCarlo", "batch_monte_carlo", "simulated_batch",
                                       "batch_statistics", "batch_yaw_nees", "chi2_bounds"),
    "msckf_jax.pipeline.runs": ("Run", "run_dataset", "replay_tracks", "open_sequence"),
    "msckf_jax.pipeline.sweep": ("load_sweep", "sweep", "run_task", "monte_carlo_on_dask"),
    "msckf_jax.cli.plots": ("plot_run", "plot_losses"),
}
_MODULE_OF = {name: module for module, names in _API.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    """The public name ``name``, imported from its module on first use."""
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'msckf_jax' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
