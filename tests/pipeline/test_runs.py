"""Run bookkeeping: progress reporting that does not flood a log, the peak memory, the
frontend observed ahead on its own thread."""

import io
import time
from pathlib import Path

import numpy as np
import pytest

from msckf_jax.errors import InputError
from msckf_jax.pipeline.online import ObserveAhead
from msckf_jax.pipeline.progress import LogProgress, progress_bar
from msckf_jax.pipeline.runs import peak_memory_mb


def test_progress_on_a_log_is_one_line_every_few_seconds():
    """Not a terminal: 600 quick frames give one line (at the end), not one per frame; with no
    minimum interval every update prints."""
    log = io.StringIO()
    with progress_bar(600, True, log) as bar:
        assert isinstance(bar, LogProgress)
        for _ in range(600):
            bar.update()
        bar.set_postfix(realtime="9.0x")
    lines = log.getvalue().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("msckf-jax: frame 600/600, ") and "realtime 9.0x" in lines[0]
    log = io.StringIO()
    with LogProgress(3, log, every_s=0.0, unit="step") as bar:
        for _ in range(3):
            bar.update()
    assert log.getvalue().splitlines()[-2:] == ["msckf-jax: step 3/3, 0 s"] * 2
    assert len(log.getvalue().splitlines()) == 4
    quiet = io.StringIO()
    with progress_bar(10, False, quiet) as bar:
        bar.update()
    assert quiet.getvalue() == ""


def _resident_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="Linux /proc")
def test_peak_memory_covers_what_this_process_held():
    before = _resident_mb()
    block = np.ones(300 * 2**20 // 8)  # 300 MiB, every page written
    held = _resident_mb()
    assert held > before + 290
    del block
    assert peak_memory_mb() >= held - 1


def test_frames_observed_ahead_come_back_in_order_one_call_at_a_time():
    """`ObserveAhead` serves a submitted frame once, finishes a submitted frame the filter
    skipped before observing the next (the frontend is sequential), never runs two calls at
    once, and raises a frontend's error where its frame is asked for."""
    calls, running = [], []

    def observe(k, nav):
        running.append(k)
        assert len(running) == 1, "two observe calls at once"
        time.sleep(0.01)
        calls.append((k, nav))
        running.pop()
        if k == 9:
            raise InputError("frame 9 is black")
        return k

    with ObserveAhead(observe) as frontend:
        assert frontend(0, "nav0") == 0
        frontend.submit(1, "nav0")
        assert frontend(1, "nav1") == 1  # the submitted call, with the estimate it was given
        frontend.submit(2, "nav1")
        assert frontend(3, "nav2") == 3  # frame 2 skipped: finished first, then frame 3
        frontend.submit(9, "nav3")
        with pytest.raises(InputError, match="black"):
            frontend(9, "nav4")
    assert calls == [(0, "nav0"), (1, "nav0"), (2, "nav1"), (3, "nav2"), (9, "nav3")]
    assert frontend.waiting_s > 0
