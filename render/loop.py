"""Loopable gait clips for export: a trajectory (or its most periodic window, found by
:func:`crawlies.creatures.loop.find_loop`) sampled at a key rate, with its root motion kept, separated or
stripped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.bodyframe import (
    BodyFacts,
    body_pose,
    checked_frames,
    root_motion,
    sample_positions,
    yaw_matrices,
)
from crawlies.creatures.loop import LoopWindow
from crawlies.creatures.trajectory import Trajectory


# -- a loop clip's samples -----------------------------------------------------------------------------
@dataclass(frozen=True)
class ClipSamples:
    """A clip sampled for export: the world pose is ``root_translation + R_y(root_yaw) · body``.

    Attributes:
        times: Key times [s] from 0, shape (K,).
        body: Node positions in the root frame [m], shape (K, N, 3).
        root_translation: Root translation [m], shape (K, 3).
        root_yaw: Root yaw [rad], shape (K,), unwrapped.
        source_times: The trajectory times [s] the keys were sampled at, shape (K,).
    """

    times: NDArray[np.float64]
    body: NDArray[np.float64]
    root_translation: NDArray[np.float64]
    root_yaw: NDArray[np.float64]
    source_times: NDArray[np.float64]


ROOT_MOTION_MODES = ("keep", "separate", "strip")


def clip_samples(traj: Trajectory, *, fps: float, root_motion_mode: str = "keep",
                 window: LoopWindow | None = None) -> ClipSamples:
    """Sample ``traj`` at ``fps`` for export, whole or over one loop ``window``.

    Root motion: ``"keep"`` puts the world positions in ``body`` (identity root); ``"separate"`` moves
    travel and turning onto the root; ``"strip"`` drops them (the clip plays in place). A loop clip starts
    at the origin facing the rest heading, has exactly ``round(period × fps) + 1`` keys (the effective
    rate differs slightly from ``fps`` so that the last key lands on the seam), and its body poses are
    closed: the seam residual is removed by a linear ramp over the cycle, so the last key equals the first.
    """
    if root_motion_mode not in ROOT_MOTION_MODES:
        raise ValueError(f"root motion: expected one of {ROOT_MOTION_MODES}, got {root_motion_mode!r}")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive frame rate, got {fps!r}")
    times, _ = checked_frames(traj)
    facts = BodyFacts.of(traj)
    if window is None:
        count = math.floor((times[-1] - times[0]) * fps + 1e-6) + 1
        source = times[0] + np.arange(count) / fps
    else:
        count = max(2, round(window.period * fps) + 1)
        source = np.linspace(window.start_time, window.stop_time, count)
    p = sample_positions(traj, source)
    clip_times = source - source[0]
    if root_motion_mode == "keep" and window is None:
        zero = np.zeros(count)
        return ClipSamples(clip_times, p, np.zeros((count, 3)), zero, source)
    translation, yaw = root_motion(p, facts)
    body = body_pose(p, translation, yaw)
    if window is not None:
        ramp = np.linspace(0.0, 1.0, count)[:, None, None]
        body = body - ramp * (body[-1] - body[0])
        translation = np.einsum("ki,fk->fi", yaw_matrices(yaw[0]), translation - translation[0])
        yaw = yaw - yaw[0]
    if root_motion_mode == "strip":
        translation, yaw = np.zeros_like(translation), np.zeros_like(yaw)
    elif root_motion_mode == "keep":
        body = translation[:, None, :] + np.einsum("fik,fnk->fni", yaw_matrices(yaw), body)
        translation, yaw = np.zeros_like(translation), np.zeros_like(yaw)
    return ClipSamples(clip_times, body, translation, yaw, source)
