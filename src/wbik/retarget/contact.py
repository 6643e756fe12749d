"""Foot contact of the human, from the height and horizontal speed of a toe keypoint."""

from __future__ import annotations

import numpy as np

from wbik.retarget.mapping import ContactRule
from wbik.retarget.terrain import Terrain


def detect_contact(toe: np.ndarray, fps: float, terrain: Terrain, rule: ContactRule) -> np.ndarray:
    """Frames (T,) in which a toe trajectory ``toe`` (T, 3) [m, after scaling] is in contact.

    In contact: horizontal speed at most ``rule.speed`` [m/s] (backward difference; frame 0
    takes frame 1's) and height above the surface under the toe at most ``rule.height`` [m].
    Runs of either state shorter than ``rule.min_duration`` then take their neighbours' state
    (first the short contacts are dropped, then the short lifts filled), so one noisy frame
    neither locks nor releases a foot. Last, a contact ends at the first frame whose toe is
    ``rule.radius`` or more (horizontally) from where the contact began; that frame is out
    of contact and the next begins a new one.
    """
    toe = np.asarray(toe, dtype=float)
    T = len(toe)
    speed = np.zeros(T)
    if T > 1:
        step = np.linalg.norm(np.diff(toe[:, :2], axis=0), axis=1) * fps
        speed[1:] = step
        speed[0] = step[0]
    height = toe[:, 2] - terrain.surface_height(toe)
    contact = (speed <= rule.speed) & (height <= rule.height)
    min_frames = max(1, round(rule.min_duration * fps))
    contact = _drop_short(contact, True, min_frames)
    contact = _drop_short(contact, False, min_frames)
    anchor = None
    for t in range(T):
        if not contact[t]:
            anchor = None
        elif anchor is None:
            anchor = toe[t, :2]
        elif np.hypot(*(toe[t, :2] - anchor)) >= rule.radius:
            contact[t] = False  # the toe has left its contact: release, start anew next frame
            anchor = None
    return contact


def _drop_short(state: np.ndarray, value: bool, min_frames: int) -> np.ndarray:
    """Runs of ``value`` shorter than ``min_frames`` flipped (clip ends included only when
    the run touches neither end: a clip that starts in a short run keeps it)."""
    out = state.copy()
    edges = np.diff(np.concatenate([[0], (state == value).astype(np.int8), [0]]))
    for start, stop in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
        if stop - start < min_frames and start > 0 and stop < len(state):
            out[start:stop] = not value
    return out
