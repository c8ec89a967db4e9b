"""From a recorded trajectory to the frames a video shows: resampling by time, failure clipping, camera path."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.spec import CreatureSpec
from crawlies.creatures.trajectory import Trajectory
from crawlies.render.camera import CameraOptions, follow_targets

#: Positions beyond this magnitude [m] count as blown up, like NaN.
SANE_BOUND = 1.0e4


@dataclass(frozen=True, eq=False)
class FramePlan:
    """What each video frame shows.

    Attributes:
        times: Trajectory time of each frame, relative to its first frame [s], shape (K,).
        source: Trajectory frame index shown (after failure clipping), shape (K,).
        positions: Node positions [m], finite, shape (K, N, 3).
        muscle_command: Muscle commands in [−1, 1], shape (K, M).
        claw_grip: Claw grips 0/1, shape (K, C).
        targets: Camera look-at points [m], shape (K, 3).
    """

    times: NDArray[np.float64]
    source: NDArray[np.int64]
    positions: NDArray[np.float64]
    muscle_command: NDArray[np.float64]
    claw_grip: NDArray[np.float64]
    targets: NDArray[np.float64]

    @property
    def frame_count(self) -> int:
        return int(self.times.shape[0])


def trajectory_creature(traj: Trajectory, creature: CreatureSpec | None) -> CreatureSpec:
    """The spec to draw ``traj`` with: ``creature`` if given, else ``traj.creature``; checked against the arrays."""
    spec = creature if creature is not None else traj.creature
    if spec is None:
        raise ValueError("trajectory: creature: expected a Trajectory with .creature set or creature=..., got None")
    f = traj.frame_count
    checks = (
        ("positions", traj.positions.shape, (f, spec.node_count, 3)),
        ("muscle_command", traj.muscle_command.shape, (f, len(spec.muscles))),
        ("claw_grip", traj.claw_grip.shape, (f, len(spec.claws))),
    )
    for name, actual, expected in checks:
        if tuple(actual) != expected:
            raise ValueError(f"trajectory: {name}: expected shape {expected} for creature {spec.name!r}, got {actual}")
    if f < 1:
        raise ValueError("trajectory: times: expected at least one frame, got 0")
    return spec


def sample_indices(
    times: NDArray[np.float64], fps: float, seconds: float | None = None
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Video frame times [s] from the first recorded time, and the recorded frame shown at each.

    Frames are ``1 / fps`` apart and span the recording (or its first ``seconds``); each shows the
    latest recorded frame at or before its time.
    """
    if not fps > 0:
        raise ValueError(f"fps: expected a positive number, got {fps!r}")
    if seconds is not None and not seconds >= 0:
        raise ValueError(f"seconds: expected a duration >= 0 [s] or None, got {seconds!r}")
    times = np.asarray(times, dtype=np.float64)
    t0 = float(times[0])
    span = float(times[-1]) - t0
    if seconds is not None:
        span = min(span, float(seconds))
    count = math.floor(span * fps + 1e-6) + 1
    rel = np.arange(count) / fps
    idx = np.searchsorted(times, t0 + rel + 1e-9, side="right") - 1
    return rel, np.clip(idx, 0, len(times) - 1)


def last_good_frames(positions: NDArray[np.float64]) -> NDArray[np.int64]:
    """For each frame, the latest frame at or before it whose positions are finite and sane (F,).

    Frames before the first good one map to the first good one; with none good, to -1.
    """
    p = np.asarray(positions, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        good = np.isfinite(p).all(axis=(1, 2)) & (np.abs(np.nan_to_num(p)) < SANE_BOUND).all(axis=(1, 2))
    if not good.any():
        return np.full(len(p), -1, dtype=np.int64)
    latest = np.maximum.accumulate(np.where(good, np.arange(len(p)), -1))
    return np.where(latest < 0, int(np.argmax(good)), latest)


def plan_frames(
    traj: Trajectory,
    spec: CreatureSpec,
    *,
    fps: float,
    camera: CameraOptions,
    seconds: float | None = None,
) -> FramePlan:
    """Sample ``traj`` at ``fps`` and compute the smoothed camera path (``camera`` already resolved)."""
    rel, idx = sample_indices(traj.times, fps, seconds)
    good = last_good_frames(traj.positions)[idx]
    if (good < 0).any():  # nothing finite was ever recorded: show the rest pose
        positions = np.broadcast_to(spec.rest_positions, (len(idx), spec.node_count, 3)).copy()
        source = np.zeros(len(idx), dtype=np.int64)
    else:
        source = good
        positions = np.asarray(traj.positions, dtype=np.float64)[source]
    command = np.nan_to_num(np.asarray(traj.muscle_command, dtype=np.float64)[source])
    grip = np.nan_to_num(np.asarray(traj.claw_grip, dtype=np.float64)[source])
    m = spec.masses
    com = (positions * m[None, :, None]).sum(axis=1) / m.sum()
    targets = follow_targets(com, 1.0 / fps, camera, rest_height=float(spec.rest_com[1]))
    return FramePlan(rel, source, positions, command, grip, targets)


def failure_label(traj: Trajectory) -> str | None:
    """The marker text for a failed rollout ("FAILED", with the step when known), else None."""
    if not traj.failed:
        return None
    return f"FAILED at step {traj.failed_step}" if traj.failed_step >= 0 else "FAILED"


def caption_text(caption: str | bool | None, traj: Trajectory | None, spec: CreatureSpec, t: float) -> str | None:
    """The caption for time ``t`` [s]: ``True`` → creature · task · fitness from metadata; a string as given.

    Either is followed by a line with the time; ``None``/``False`` → no caption.
    """
    if caption is None or caption is False:
        return None
    if caption is True:
        meta = traj.metadata if traj is not None else {}
        parts = [spec.name]
        if meta.get("task"):
            parts.append(str(meta["task"]))
        fitness = meta.get("fitness")
        if isinstance(fitness, (int, float)) and not isinstance(fitness, bool):
            parts.append(f"fitness {fitness:.4g}")
        head = "  ·  ".join(parts)
    else:
        head = str(caption)
    return f"{head}\nt = {t:.2f} s"
