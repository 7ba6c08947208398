"""Frontend benchmark: median milliseconds per 752x480 frame by stage, on the shipped frames.

``python -m msckf_jax.frontend.bench``. The twelve shipped EuRoC V1_01 frames are played
forwards and backwards (so every step tracks the previous image); the first steps warm up the
compiled camera functions and are not counted. Stages: ``pyramid`` (image preparation; the KLT
pyramids themselves are built inside ``cv2.calcOpticalFlowPyrLK`` and count as ``track``),
``track`` (prediction, forward-backward KLT, undistortion), ``ransac``, ``detect`` (pruning
and FAST), ``total``.
"""

import numpy as np

from msckf_jax.config import default_config_path, load_config
from msckf_jax.datasets import shipped
from msckf_jax.datasets.euroc_images import iter_images
from msckf_jax.frontend.camera import camera_from_config
from msckf_jax.frontend.tracker import TrackerConfig, initial_state, track_frame

STAGES = ("pyramid", "track", "ransac", "detect")


def bench_frontend(passes: int = 4, warmup: int = 5, config: TrackerConfig | None = None) -> dict:
    """Median ms per frame for each stage and in total, and the median number of tracks."""
    config = config or TrackerConfig()
    cam = camera_from_config(load_config(default_config_path()).camera)
    frames = [image for _, image in iter_images(shipped("euroc_v1_01_micro"))]
    sequence = (frames + frames[-2:0:-1]) * passes
    state, _ = initial_state(config, cam, sequence[0])
    rows, counts = [], []
    for k, image in enumerate(sequence[1:]):
        timings = dict.fromkeys(STAGES, 0.0)
        state, tracks = track_frame(config, cam, state, image, timings=timings)
        if k >= warmup:
            rows.append([timings[s] for s in STAGES])
            counts.append(len(tracks.ids))
    ms = 1e3 * np.asarray(rows)
    result = {s: float(np.median(ms[:, i])) for i, s in enumerate(STAGES)}
    result["total"] = float(np.median(ms.sum(axis=1)))
    result["frames"] = len(rows)
    result["tracks"] = float(np.median(counts))
    return result


if __name__ == "__main__":
    for name, value in bench_frontend().items():
        print(f"{name:8s} {value:8.3f}")
