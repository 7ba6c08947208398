"""The compiled scan replay against the step-by-step filter on the real V1_01 tracks."""


import numpy as np
import pytest

from msckf_jax.config import with_filter
from msckf_jax.pipeline.initialization import nav_state_at
from msckf_jax.pipeline.online import run_tracks
from msckf_jax.pipeline.replay import pad_sequence, prepare, replay, replay_program, slice_tracks
from tests.helpers import compiled_variants

SLICE_S = 6.0  # s of real tracks per test sequence (121 frames)


def real_slice(tracks, gt, config, start_s):
    """Tracks, start state and padded sequence of ``SLICE_S`` s from ``start_s`` s in."""
    t0 = float(tracks.frame_t[0]) + start_s
    part = slice_tracks(tracks, t0, t0 + SLICE_S)
    nav0 = nav_state_at(gt, float(part.frame_t[0]))
    return part, nav0, prepare(part, config, nav0)


@pytest.fixture(scope="module")
def first_slice(v101_tracks, v101_groundtruth, config):
    return real_slice(v101_tracks, v101_groundtruth, config, 0.0)


def assert_replay_equals_step_by_step(tracks, nav0, padded, config):
    ref = run_tracks(tracks, config, nav0)
    out = replay(config.noise, padded, nav0, config)
    assert ref.resets == 0 and len(ref.t) == padded.t.shape[0]
    for name in ("p_n", "q_nb", "v_n", "P_imu"):
        assert np.max(np.abs(np.asarray(getattr(out, name)) - getattr(ref, name))) < 1e-9, name
    for name in ("used", "gated", "failed", "dof", "still", "slam_used", "landmarks"):
        assert np.array_equal(np.asarray(getattr(out.reports, name)),
                              getattr(ref.reports, name)), name
    for name in ("nis", "slam_nis"):
        np.testing.assert_allclose(np.asarray(getattr(out.reports, name)),
                                   getattr(ref.reports, name), rtol=1e-9, atol=1e-9)
    return ref


@pytest.mark.parametrize("landmarks", [0, 25])
def test_replay_equals_step_by_step(v101_tracks, v101_groundtruth, config, landmarks):
    """The first 6 s (still start with ZUPT, then take-off): same numbers as run_tracks, with
    and without landmarks."""
    config = with_filter(config, max_slam_features=landmarks)
    ref = assert_replay_equals_step_by_step(
        *real_slice(v101_tracks, v101_groundtruth, config, 0.0), config)
    assert ref.reports.still.any() and ref.reports.used.sum() > 0
    assert (ref.reports.slam_used.sum() > 0) == (landmarks > 0)


def test_whole_real_replay_equals_step_by_step(v101_tracks, v101_groundtruth, config):
    """All 30 s (601 frames) of the real tracks."""
    nav0 = nav_state_at(v101_groundtruth, float(v101_tracks.frame_t[0]))
    padded = prepare(v101_tracks, config, nav0)
    assert padded.imu.dt.shape[1] < config.filter.max_imu_per_frame  # trimmed to the need
    ref = assert_replay_equals_step_by_step(v101_tracks, nav0, padded, config)
    assert len(ref.t) == 601 and ref.reports.used.sum() > 100
    assert ref.reports.slam_used.sum() > 2000


def test_one_compilation_per_shape(first_slice, v101_tracks, v101_groundtruth, config):
    """A second sequence of the same shape reuses the compiled replay; widening a sequence's
    IMU and update rows (`pad_sequence`) changes no number."""
    _, nav0, padded = first_slice
    _, nav1, other = real_slice(v101_tracks, v101_groundtruth, config, 12.0)
    assert other.t.shape == padded.t.shape
    widths = [max(a.shape[1], b.shape[1]) for a, b in ((padded.imu.dt, other.imu.dt),
                                                        (padded.plan.update_rows,
                                                         other.plan.update_rows))]
    narrow = replay(config.noise, padded, nav0, config)
    padded, other = (pad_sequence(s, *widths) for s in (padded, other))
    program = replay_program(config)
    replay(config.noise, padded, nav0, config)
    compiled = compiled_variants(program)
    out = replay(config.noise, other, nav1, config)
    assert compiled_variants(program) == compiled
    wide = replay(config.noise, padded, nav0, config)
    assert np.abs(np.asarray(wide.p_n) - np.asarray(narrow.p_n)).max() < 1e-9
    assert np.all(np.isfinite(np.asarray(out.p_n)))
    assert float(np.linalg.norm(np.asarray(out.p_n[-1]) - np.asarray(nav1.p_n))) > 0.1
