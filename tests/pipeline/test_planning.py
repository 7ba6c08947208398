"""Host-side planning: IMU chunking between frames, promotion of long tracks to landmarks."""

import jax
import numpy as np
import pytest

from msckf_jax.core.filter import make_filter
from msckf_jax.core.state import nav_state
from msckf_jax.datasets.sequence import ImuSamples
from msckf_jax.pipeline.planning import (
    ImuWindow,
    StillTest,
    TrackPlanner,
    frame_chunk_width,
    imu_chunks,
)


def test_imu_chunks_any_spacing():
    t = np.array([0.0, 0.004, 0.011, 0.013, 0.03])
    gyro = np.outer(t, [1.0, 2.0, 3.0])
    chunks = imu_chunks(t, gyro, gyro, 0.002, 0.02, capacity=3)
    dt = np.concatenate([np.asarray(c.dt) for c in chunks])
    assert np.allclose(dt[dt > 0], [0.002, 0.007, 0.002, 0.007])
    assert np.isclose(dt.sum(), 0.018)
    # interval means of a linear signal are its midpoint values
    g = np.concatenate([np.asarray(c.gyro_b) for c in chunks])[dt > 0]
    mids = np.array([0.003, 0.0075, 0.012, 0.0165])
    assert np.allclose(g, np.outer(mids, [1.0, 2.0, 3.0]))
    # an interval between samples over max_gap_s apart is marked unmeasured; padding is not
    for max_gap_s, marked in ((np.inf, [0, 0, 0, 0]), (0.01, [0, 0, 0, 1]), (0.005, [0, 1, 0, 1])):
        chunks = imu_chunks(t, gyro, gyro, 0.002, 0.02, capacity=3, max_gap_s=max_gap_s)
        flags = np.concatenate([np.asarray(c.unmeasured) for c in chunks])
        np.testing.assert_array_equal(flags[dt > 0], marked)
        assert not flags[dt == 0].any()
    with pytest.raises(ValueError, match="do not cover"):
        imu_chunks(t, gyro, gyro, 0.0, 0.05, capacity=3)


def test_trimmed_imu_chunks_propagate_as_the_full_width_ones(config):
    """Online, a frame's chunk is padded to a power of two (at least 8), not to the capacity:
    the same intervals, and propagating them gives the full-width chunk's state."""
    rng = np.random.default_rng(4)
    t = np.cumsum(rng.uniform(0.004, 0.006, 60))
    gyro, accel = rng.normal(size=(60, 3)), rng.normal(size=(60, 3)) + [0.0, 0.0, 9.81]
    filt = make_filter(config)
    state0 = filt.init(nav_state(t[0], [1.0, 0, 0, 0], [0.5, 0, 0], [0, 0, 0]), config.noise)
    for t1, widths in ((t[0] + 0.05, [16]), (t[0] + 0.02, [8]), (t[-1], [32, 32])):
        full = imu_chunks(t, gyro, accel, t[0], t1, capacity=32)
        trimmed = imu_chunks(t, gyro, accel, t[0], t1, capacity=32, trim=True)
        assert [len(c.dt) for c in trimmed] == widths
        assert sum(np.count_nonzero(c.dt) for c in trimmed) == sum(
            np.count_nonzero(c.dt) for c in full)
        _assert_same_propagation(filt, state0, full, trimmed, config.noise, rtol=1e-14)


def _assert_same_propagation(filt, state0, chunks_a, chunks_b, noise, rtol):
    """Propagating ``state0`` through either list of chunks gives the same state."""
    states = []
    for chunks in (chunks_a, chunks_b):
        state = state0
        for chunk in chunks:
            state = filt.propagate(state, chunk, noise)
        states.append(state)
    for a, b in zip(*(jax.tree.leaves(s) for s in states)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=rtol, atol=1e-18)


def test_the_frame_chunk_holds_the_last_intervals_at_one_width(config):
    """Online, a frame propagates in its frame program a chunk of one width (``last_width``):
    it holds the frame interval's last intervals, those before it come in chunks of their own,
    in order, and propagating them all gives the full-width chunks' state; at the start (no
    interval) the chunk is padding, which leaves the state as it is."""
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.004, 0.006, 60))
    gyro, accel = rng.normal(size=(60, 3)), rng.normal(size=(60, 3)) + [0.0, 0.0, 9.81]
    filt = make_filter(config)
    state0 = filt.init(nav_state(t[0], [1.0, 0, 0, 0], [0.5, 0, 0], [0, 0, 0]), config.noise)
    for t1, widths in ((t[0] + 0.05, [16]), (t[0] + 0.02, [16]), (t[-1], [32, 16, 16])):
        full = imu_chunks(t, gyro, accel, t[0], t1, capacity=32)
        framed = imu_chunks(t, gyro, accel, t[0], t1, capacity=32, trim=True, last_width=16)
        assert [len(c.dt) for c in framed] == widths
        for field in ("dt", "gyro_b", "accel_b"):
            steps = [np.asarray(getattr(c, field))[np.asarray(c.dt) > 0] for c in framed]
            np.testing.assert_array_equal(
                np.concatenate(steps), np.concatenate(
                    [np.asarray(getattr(c, field))[np.asarray(c.dt) > 0] for c in full]))
        assert np.count_nonzero(framed[-1].dt) == min(16, sum(np.count_nonzero(c.dt)
                                                             for c in full))
        _assert_same_propagation(filt, state0, full, framed, config.noise, rtol=1e-13)
    (padding,) = imu_chunks(t, gyro, accel, t[3], t[3], capacity=32, trim=True, last_width=16)
    assert len(padding.dt) == 16 and not np.any(padding.dt)
    for a, b in zip(jax.tree.leaves(filt.propagate(state0, padding, config.noise)),
                    jax.tree.leaves(state0)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("camera_hz, imu_hz, width", [(20, 200, 16), (30, 200, 8),
                                                      (20, 400, 32), (4, 200, 32)])
def test_frame_chunk_width_fits_a_frame_interval(camera_hz, imu_hz, width):
    """The frame chunk holds a median frame interval's IMU intervals (one more where the frame
    falls between two samples), as a power of two, at most the capacity."""
    t = np.arange(0.0, 2.0, 1.0 / imu_hz)
    imu = ImuSamples(t, np.zeros((len(t), 3)), np.zeros((len(t), 3)))
    assert frame_chunk_width(np.arange(0.1, 1.9, 1.0 / camera_hz), imu, 32) == width


def _planner(max_landmarks):
    still = StillTest(disparity_px=0.5, gravity=9.81, accel_sigma=0.04)
    return TrackPlanner(max_features=8, max_clones=4, max_update=8, focal_px=100.0, still=still,
                        max_landmarks=max_landmarks)


def test_tracks_that_outlive_the_window_become_landmarks():
    """Six tracks seen in every frame of a 4-clone window with 2 landmark slots: when the first
    clone leaves, two of them are promoted (their rows initialize the landmarks and are freed),
    their later observations go to the landmark slots, and a lost one frees its slot for the
    next track that outlives the window."""
    planner, window = _planner(2), ImuWindow(np.zeros(3), np.zeros(3), 0.0)
    ids = np.arange(6)

    def plan(k, ids):
        xy = 0.1 * k + 0.01 * ids[:, None] * np.ones(2)  # 10 px per frame: moving
        return planner.plan(ids, xy, window)

    for k in range(4):
        p, stats = plan(k, ids)
        assert not p.promote.any() and stats.promoted == 0
    p, stats = plan(4, ids)
    assert stats.promoted == 2 and p.promote.sum() == 2
    assert sorted(p.promote_slot[p.promote]) == [0, 1]
    promoted_rows = p.update_rows[p.promote]
    assert p.clear[promoted_rows].all() and not p.seen[promoted_rows].any()
    assert p.landmark_seen.all() and not p.landmark_drop.any()
    assert p.seen.sum() == 4  # the other four tracks start afresh in their rows
    p, _ = plan(5, ids)
    assert p.landmark_seen.all() and not p.promote.any()
    landmark_ids = sorted(planner.landmark_of_id)
    assert np.allclose(p.landmark_xy[[planner.landmark_of_id[i] for i in landmark_ids]],
                       0.5 + 0.01 * np.asarray(landmark_ids)[:, None] * np.ones(2))
    lost = landmark_ids[0]
    freed = planner.landmark_of_id[lost]
    p, _ = plan(6, ids[ids != lost])
    assert p.landmark_drop[freed] and not p.landmark_seen[freed] and freed in planner.landmark_free


def test_without_landmark_slots_long_tracks_start_afresh():
    planner, window = _planner(0), ImuWindow(np.zeros(3), np.zeros(3), 0.0)
    ids = np.arange(6)
    for k in range(5):
        p, stats = planner.plan(ids, 0.1 * k + np.zeros((6, 2)), window)
    assert p.update_valid.sum() == 6 and not p.promote.any() and stats.promoted == 0
    assert p.seen.sum() == 6 and p.landmark_xy.shape == (0, 2)


def test_tracks_over_the_update_capacity_wait_for_a_later_update():
    """Twelve tracks seen in every frame of a 4-clone window, update capacity 8: when the first
    clone leaves all twelve are due; the two lost ones are used first (they cannot wait), six
    still-tracked ones fill the update, and the four over capacity keep their rows (and
    observations) and are used at the next frame: nothing is dropped."""
    still = StillTest(disparity_px=0.5, gravity=9.81, accel_sigma=0.04)
    planner = TrackPlanner(max_features=16, max_clones=4, max_update=8, focal_px=100.0,
                           still=still)
    window = ImuWindow(np.zeros(3), np.zeros(3), 0.0)

    def plan(k, ids):
        return planner.plan(ids, 0.1 * k + 0.01 * ids[:, None] * np.ones(2), window)

    ids = np.arange(12)
    for k in range(4):
        plan(k, ids)
    rows = np.array([planner.row_of_id[i] for i in range(12)])
    p, stats = plan(4, ids[ids < 10])  # tracks 10 and 11 lost
    used = set(p.update_rows[p.update_valid].tolist())
    assert stats.candidates == 12 and len(used) == 8 and {rows[10], rows[11]} <= used
    assert stats.over_capacity == 0 and stats.too_short == 0
    waiting = [r for r in rows[:10] if r not in used]
    assert len(waiting) == 4 and not p.clear[waiting].any() and p.seen[waiting].all()
    assert p.clear[sorted(used)].all()
    p, stats = plan(5, ids[ids < 10])
    assert sorted(p.update_rows[p.update_valid]) == sorted(waiting)
    assert stats.candidates == 4 and stats.over_capacity == 0
    assert planner.obs[waiting].sum() == 4 * 1  # cleared after use, seen anew
