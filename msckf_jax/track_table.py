"""Host side of the track table: feature ids to fixed rows, and each frame's update plan.

The plan depends only on the tracks, never on the filter state, so a whole sequence can be
planned ahead (for `lax.scan` replay) or frame by frame (online). Window slots are a ring:
frame ``k`` takes slot ``k mod N``; when that slot still holds a clone (the window is full),
the oldest clone is marginalized first (oldest-first rule), and every feature seen in it is
used in this frame's update, together with the features whose track ended. A used row is
cleared; a track that goes on starts afresh in the same row, so each observation is used once.
"""

from typing import NamedTuple

import numpy as np


class FramePlan(NamedTuple):
    """Device inputs of one frame (fixed shapes except the bucketed ``update_rows``)."""

    slot: np.ndarray  # () int32, window slot of this frame's clone
    frame: np.ndarray  # () int32, frame index
    xy: np.ndarray  # (F, 2) this frame's observation per row
    seen: np.ndarray  # (F,) bool
    update_rows: np.ndarray  # (K,) int32, rows used in this frame's update
    update_valid: np.ndarray  # (K,) bool
    clear: np.ndarray  # (F,) bool, rows forgotten after the update
    still: np.ndarray  # () bool, the image did not move (zero-velocity update)


class PlanStats(NamedTuple):
    """Host-side bookkeeping of one frame."""

    candidates: int  # rows due for an update
    dropped: int  # due rows not used (too short, or over the update capacity)
    overflow: int  # new tracks not admitted because the table was full
    disparity_px: float  # median image motion of the features seen in the last frame too


def bucket_size(n: int, max_update: int) -> int:
    """Compiled update size for ``n`` features: 0, 8 or ``max_update``."""
    return 0 if n == 0 else (8 if n <= 8 else max_update)


class TrackPlanner:
    """Assigns feature ids to table rows and plans each frame's update."""

    def __init__(self, max_features: int, max_clones: int, max_update: int, focal_px: float,
                 still_disparity_px: float, min_observations: int = 3):
        self.F, self.N, self.K = max_features, max_clones, max_update
        self.focal_px, self.still_px = focal_px, still_disparity_px
        self.min_obs = min_observations
        self.row_of_id: dict[int, int] = {}
        self.free = list(range(max_features - 1, -1, -1))
        self.obs = np.zeros((max_features, max_clones), dtype=bool)
        self.last_xy: dict[int, np.ndarray] = {}
        self.slot_used = np.zeros(max_clones, dtype=bool)
        self.frame = 0

    def plan(self, ids, xy) -> tuple[FramePlan, PlanStats]:
        """Plan the next frame, whose features are ``ids`` (n,) at ``xy`` (n, 2)."""
        ids = [int(i) for i in ids]
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        slot = self.frame % self.N
        current = set(ids)
        active = [r for r in self.row_of_id.values() if self.obs[r].any()]
        lost = {r for i, r in self.row_of_id.items() if i not in current}
        due = set(lost)
        if self.slot_used[slot]:
            due |= {r for r in active if self.obs[r, slot]}
        due = sorted(due, key=lambda r: (-int(self.obs[r].sum()), r))
        usable = [r for r in due if self.obs[r].sum() >= self.min_obs][: self.K]
        K = bucket_size(len(usable), self.K)
        rows = np.zeros(K, dtype=np.int32)
        rows[: len(usable)] = usable
        valid = np.arange(K) < len(usable)
        clear = np.zeros(self.F, dtype=bool)
        clear[list(due)] = True
        # bookkeeping mirrors the device: clear, marginalize the slot, record this frame
        self.obs[clear] = False
        self.obs[:, slot] = False
        for i, r in [(i, r) for i, r in self.row_of_id.items() if i not in current]:
            del self.row_of_id[i]
            self.free.append(r)
        seen = np.zeros(self.F, dtype=bool)
        frame_xy = np.zeros((self.F, 2))
        overflow = 0
        moved = [np.linalg.norm(p - self.last_xy[i]) * self.focal_px
                 for i, p in zip(ids, xy) if i in self.last_xy]
        self.last_xy = dict(zip(ids, xy))
        for i, p in zip(ids, xy):
            r = self.row_of_id.get(i)
            if r is None:
                if not self.free:
                    overflow += 1
                    continue
                r = self.row_of_id[i] = self.free.pop()
            seen[r], frame_xy[r] = True, p
        self.obs[:, slot] = seen
        self.slot_used[slot] = True
        disparity = float(np.median(moved)) if len(moved) >= 5 else np.inf
        plan = FramePlan(
            slot=np.int32(slot), frame=np.int32(self.frame), xy=frame_xy, seen=seen,
            update_rows=rows, update_valid=valid, clear=clear,
            still=np.bool_(disparity < self.still_px),
        )
        self.frame += 1
        return plan, PlanStats(len(due), len(due) - len(usable), overflow, disparity)
