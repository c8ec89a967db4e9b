"""The most periodic window of a trajectory: where a gait repeats itself, and how closely (NumPy only).

Poses are compared in the root frame of :mod:`crawlies.creatures.bodyframe` (root translation and yaw,
and the *body pose*: node positions in that frame, unchanged by travel and turning, p_i(t) = c(t) +
R_y(ψ(t)) · b_i(t)), shared with the gait analysis. The exporter (:mod:`crawlies.render.loop`) cuts the
window this finds into a seamless clip; the loop term of the walk tasks and the gait report measure it.

The loop search compares body poses one period apart, in the manner of the average magnitude
difference function used for pitch detection, but over two-cycle windows (a gait usually settles
after a transient, and may change later): the candidate period L whose best window's second cycle
repeats its first most closely is the gait period; within that window, the start whose pose and
velocity match best one period later, refined to a fraction of a frame, is the loop's seam. The
*loop error* is the body-relative pose mismatch at that seam: RMS over nodes of
|b_i(stop) − b_i(start)|, in body lengths. Given the controller's period, seams a whole number of
controller periods apart are searched too, and the better seam is kept.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.bodyframe import (
    BodyFacts,
    body_pose,
    body_pose_at,
    checked_frames,
    root_motion,
    sample_positions,
    yaw_matrices,
)
from crawlies.creatures.trajectory import Trajectory

#: Pairwise comparisons use at most this many frames (longer trajectories are strided for the search).
MAX_SEARCH_FRAMES = 1500
#: A window whose body poses spread (RMS distance of the nodes from their mean positions) less than
#: this fraction of the body length does not move enough to be a gait: standing still is not a loop.
MIN_MOTION = 0.01
#: Candidate periods whose mismatch ratio is within this of the best one's are equally good; the
#: shortest of them wins, so a gait is not reported at twice its period.
PERIOD_TOLERANCE = 0.05


@dataclass(frozen=True)
class LoopWindow:
    """The most periodic window of a trajectory and how well it loops.

    Attributes:
        start_time, stop_time: The window [s] on the trajectory's clock; the pose at ``stop_time``
            (interpolated between frames) is the one that best matches the pose at ``start_time``.
        start_frame: Index of the trajectory frame nearest ``start_time`` (the seam may lie between frames).
        period: ``stop_time - start_time`` [s].
        loop_error: RMS over nodes of the body-relative position mismatch at the seam, in body lengths.
        loop_error_max: The largest node's mismatch at the seam, in body lengths.
        velocity_error: RMS body-relative velocity mismatch at the seam [body lengths/s].
        periodicity: RMS mismatch between the two cycles of the best two-cycle window, over the RMS
            distance between two of its poses: 0 for a perfectly periodic motion, about 1 for none
            (inf when the body hardly moves).
        motion: RMS spread of the body poses over the window (distance of the nodes from their mean
            positions), in body lengths: how much there is to loop.
        periodic: Whether the motion is periodic (``periodicity`` below the threshold, and it moves).
        reason: One line saying why it is or is not periodic.
        travel: Root displacement over one cycle [m], shape (3,), in the root frame at the start.
        yaw_change: Root yaw change over one cycle [rad].
        body_length: The unit of the errors [m].
        controller_cycles: How many controller periods the loop spans when its seam was locked to the
            controller's phase (``find_loop(controller_period=...)``), else None.
    """

    start_time: float
    stop_time: float
    start_frame: int
    period: float
    loop_error: float
    loop_error_max: float
    velocity_error: float
    periodicity: float
    motion: float
    periodic: bool
    reason: str
    travel: tuple[float, float, float]
    yaw_change: float
    body_length: float
    controller_cycles: int | None = None

    def to_dict(self) -> dict:
        """JSON-ready form (stored in a clip's extras); a non-finite number becomes None (strict JSON)."""
        out = asdict(self) | {"travel": list(self.travel)}
        return {k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in out.items()}

    def summary(self) -> str:
        """One line for humans."""
        cycles = f", {self.controller_cycles} controller cycles" if self.controller_cycles else ""
        return (f"loop {self.start_time:.3f}-{self.stop_time:.3f} s (period {self.period:.3f} s{cycles}), loop error "
                f"{100 * self.loop_error:.2f} % of body length (worst node {100 * self.loop_error_max:.2f} %), "
                f"travel {np.linalg.norm(self.travel):.3f} m per cycle; {self.reason}")


# -- the loop search -----------------------------------------------------------------------------------
def _pairwise_mean_sq(x: NDArray[np.float64], node_count: int) -> NDArray[np.float64]:
    """Mean over nodes of squared distances between all frames of x (F, N*3): shape (F, F)."""
    sq = np.einsum("fi,fi->f", x, x)
    d2 = sq[:, None] + sq[None, :] - 2.0 * (x @ x.T)
    return np.maximum(d2, 0.0) / node_count


def _pick_period(ratios: NDArray[np.float64]) -> int:
    """Index into the candidate periods: the shortest interior local minimum about as good as the best."""
    e = ratios
    best = float(e.min())
    interior = [k for k in range(1, len(e) - 1) if e[k] <= e[k - 1] and e[k] <= e[k + 1]]
    good = [k for k in interior if e[k] <= best + PERIOD_TOLERANCE]
    return good[0] if good else int(np.argmin(e))


def _cycle_ratios(body: NDArray[np.float64], periods: NDArray[np.int64], min_motion: float):
    """For each candidate period L (frames): the best two-cycle window's mismatch ratio and its start.

    The ratio of a window [s, s + 2L) is the RMS mismatch between its two cycles, frame by frame, over
    the RMS distance between two of its poses drawn at random (√2 × the poses' RMS spread): 0 when the
    second cycle repeats the first exactly, about 1 when the motion is unrelated to itself L frames on.
    Windows that hardly move (spread below ``min_motion`` [m]) are skipped (ratio inf).
    """
    frame_count, node_count = body.shape[:2]
    d2 = _pairwise_mean_sq(body.reshape(frame_count, -1), node_count)
    first = np.concatenate([np.zeros((1, node_count, 3)), np.cumsum(body, axis=0)])
    second = np.concatenate([[0.0], np.cumsum((body**2).sum(axis=-1).mean(axis=-1))])
    ratios, starts = np.full(len(periods), np.inf), np.zeros(len(periods), dtype=int)
    for k, length in enumerate(periods):
        seam = np.concatenate([[0.0], np.cumsum(np.diagonal(d2, offset=int(length)))])
        count = frame_count - 2 * length + 1
        mismatch = (seam[length : length + count] - seam[:count]) / length
        mean = (first[2 * length : 2 * length + count] - first[:count]) / (2 * length)
        spread = (second[2 * length : 2 * length + count] - second[:count]) / (2 * length)
        spread = np.maximum(spread - (mean**2).sum(axis=-1).mean(axis=-1), 0.0)
        ratio = np.where(spread > min_motion**2, np.sqrt(mismatch / np.maximum(2.0 * spread, 1e-300)), np.inf)
        starts[k] = int(np.argmin(ratio))
        ratios[k] = ratio[starts[k]]
    return ratios, starts


def _seam_costs(body: NDArray[np.float64], velocity: NDArray[np.float64], starts, stops, tau: float):
    """Seam cost: mean squared pose mismatch plus (τ × velocity mismatch)², per (start, stop) pair."""
    dp = body[stops] - body[starts]
    dv = velocity[stops] - velocity[starts]
    return (dp**2).sum(axis=-1).mean(axis=-1) + tau**2 * (dv**2).sum(axis=-1).mean(axis=-1)


def find_loop(
    traj: Trajectory,
    *,
    min_period: float = 0.25,
    max_period: float | None = None,
    threshold: float = 0.1,
    controller_period: float | None = None,
    settle: float = 0.0,
) -> LoopWindow:
    """Find the most periodic window of ``traj`` and measure its loop error.

    Without a controller period, the period is the one whose best two-cycle window repeats itself most
    closely (see :func:`_cycle_ratios`; the shortest of the near-best periods, so not a multiple of the
    gait's); the seam is the start within that window, a few frames either side of the period, whose pose
    and velocity (scaled by period / 2π) match best one period later, refined to 1/40 of a frame.

    With ``controller_period`` P (the period of the controller that drove the motion), a gait that is
    locked to its controller repeats after a whole number of controller cycles, so seams exactly k·P
    apart are searched as well (poses between frames are interpolated; the controller's phase then
    matches at the seam too): see :func:`_locked_loop`. Of the two seams (both cut from the recorded
    motion, neither blended) the one with the smaller loop error is returned.

    Args:
        traj: A recorded rollout with uniformly spaced frames.
        min_period: Shortest gait period considered [s].
        max_period: Longest gait period considered [s]; default half the searched duration (two cycles).
        threshold: Largest ``periodicity`` still called periodic.
        controller_period: Period of the controller [s], if it has one.
        settle: Ignore the first ``settle`` seconds of the trajectory (the transient from rest).

    Raises:
        ValueError: the trajectory failed, is malformed, or is too short for ``min_period`` after ``settle``.
    """
    times, positions = checked_frames(traj)
    facts = BodyFacts.of(traj)
    step = np.diff(times)
    dt = float(step.mean())
    if np.ptp(step) > 0.01 * dt:
        raise ValueError(f"find_loop: times: expected uniform frame spacing, got steps from {step.min()} to "
                         f"{step.max()} s")
    if not (math.isfinite(settle) and 0.0 <= settle < times[-1] - times[0]):
        raise ValueError(f"find_loop: settle: expected 0 <= settle < {times[-1] - times[0]:.3f} s (the duration), "
                         f"got {settle!r}")
    if controller_period is not None and not (math.isfinite(controller_period) and controller_period > 0):
        raise ValueError(f"find_loop: controller_period: expected a positive period [s], got {controller_period!r}")
    first = int(np.searchsorted(times, times[0] + settle - 1e-9 * dt))
    times, positions = times[first:], positions[first:]
    duration = float(times[-1] - times[0])
    max_period = duration / 2.0 if max_period is None else min(float(max_period), duration / 2.0)
    body = body_pose(positions, *root_motion(positions, facts))
    velocity = np.gradient(body, times, axis=0) if len(times) > 1 else np.zeros_like(body)
    free = _free_loop(traj, facts, times, body, velocity, min_period=min_period, max_period=max_period,
                      threshold=threshold, frame_offset=first)
    if controller_period is None:
        return free
    locked = _locked_loop(traj, facts, times, controller_period, min_period=min_period, max_period=max_period,
                          threshold=threshold, frame_offset=first)
    if locked is None:
        return free
    # Both are seams of the recorded motion itself; the one that closes better wins (a cycle that moves first).
    return min((locked, free), key=lambda w: (w.motion < MIN_MOTION, w.loop_error))


def _free_loop(traj, facts: BodyFacts, times, body, velocity, *, min_period: float, max_period: float,
               threshold: float, frame_offset: int) -> LoopWindow:
    """The search of :func:`find_loop` over every frame lag (no controller period)."""
    first, dt, duration = frame_offset, float(np.diff(times).mean()), float(times[-1] - times[0])
    stride = max(1, math.ceil(len(times) / MAX_SEARCH_FRAMES))
    lo, hi = max(1, math.ceil(min_period / (dt * stride) - 1e-9)), math.floor(max_period / (dt * stride) + 1e-9)
    if hi < lo + 2:
        raise ValueError(f"find_loop: a {duration:.3f} s trajectory is too short for periods from {min_period} s to "
                         f"{max_period:.3f} s (it must hold two cycles)")
    periods = np.arange(lo, hi + 1)
    ratios, starts = _cycle_ratios(body[::stride], periods, MIN_MOTION * facts.body_length)
    if not np.isfinite(ratios).any():
        return _window(traj, facts, times, body, velocity, float(times[0]), float(times[lo * stride]),
                       start_frame=first, periodicity=math.inf, threshold=threshold)
    pick = _pick_period(ratios)
    period, region = int(periods[pick]) * stride, int(starts[pick]) * stride
    start, stop = _best_seam(body, velocity, period, region, stride, dt)
    stop_time = _refine_stop(body, velocity, times, start, stop, period * dt / (2 * math.pi))
    return _window(traj, facts, times, body, velocity, float(times[start]), stop_time, start_frame=first + start,
                   periodicity=float(ratios[pick]), threshold=threshold)


def _locked_loop(traj, facts: BodyFacts, times, period: float, *, min_period: float, max_period: float,
                 threshold: float, frame_offset: int) -> LoopWindow | None:
    """The best loop whose period is a whole number k of controller periods, or None if none fits.

    Body poses are resampled on a grid of step h = period / m (m whole, h about the frame spacing), so
    every candidate lag k·m samples is exactly k controller periods. For each k, the seam is the grid
    start whose pose and velocity (scaled by k·period / 2π) match best k periods later, among cycles
    that move; the shortest k whose seam cost is within 10 % of the best k's wins. ``periodicity`` is
    that k's best two-cycle mismatch ratio (as in :func:`_cycle_ratios`).
    """
    dt = float(np.diff(times).mean())
    per = max(1, round(period / dt))
    step = period / per
    counts = [k for k in range(1, math.floor(max_period / period + 1e-9) + 1) if k * period >= min_period - 1e-9]
    if not counts:
        return None
    grid = times[0] + step * np.arange(math.floor((times[-1] - times[0]) / step + 1e-9) + 1)
    body = body_pose_at(traj, grid, facts)
    velocity = np.gradient(body, step, axis=0)
    min_spread = (MIN_MOTION * facts.body_length) ** 2
    cumulative = np.concatenate([np.zeros((1, *body.shape[1:])), np.cumsum(body, axis=0)])
    cumulative_sq = np.concatenate([[0.0], np.cumsum((body**2).sum(axis=-1).mean(axis=-1))])
    best = []  # per k: (seam cost, start sample, periodicity)
    for k in counts:
        lag = k * per
        starts = np.arange(len(grid) - lag)
        cost = _seam_costs(body, velocity, starts, starts + lag, k * period / (2 * math.pi))
        mean = (cumulative[starts + lag + 1] - cumulative[starts]) / (lag + 1)
        spread = (cumulative_sq[starts + lag + 1] - cumulative_sq[starts]) / (lag + 1)
        moving = spread - (mean**2).sum(axis=-1).mean(axis=-1) > min_spread
        if not moving.any():
            best.append((math.inf, 0, math.inf))
            continue
        start = int(np.argmin(np.where(moving, cost, np.inf)))
        periodicity, _ = _cycle_ratios_at(body, lag, MIN_MOTION * facts.body_length)
        best.append((float(cost[start]), start, periodicity))
    costs = np.array([b[0] for b in best])
    if not np.isfinite(costs).any():
        return _window(traj, facts, grid, body, velocity, float(grid[0]), float(grid[0] + counts[0] * period),
                       start_frame=frame_offset, periodicity=math.inf, threshold=threshold)
    pick = next(i for i, c in enumerate(costs) if c <= 1.1 * costs.min() + 1e-300)
    _, start, periodicity = best[pick]
    start_time = float(grid[start])
    start_frame = frame_offset + round((start_time - times[0]) / dt)
    window = _window(traj, facts, grid, body, velocity, start_time, start_time + counts[pick] * period,
                     start_frame=start_frame, periodicity=periodicity, threshold=threshold)
    return replace(window, controller_cycles=counts[pick])


def _cycle_ratios_at(body: NDArray[np.float64], lag: int, min_motion: float) -> tuple[float, int]:
    """The best two-cycle mismatch ratio at one ``lag`` [samples] and its window start (see :func:`_cycle_ratios`)."""
    frame_count = body.shape[0]
    count = frame_count - 2 * lag + 1
    if count < 1:
        return math.inf, 0
    d = ((body[lag:] - body[:-lag]) ** 2).sum(axis=-1).mean(axis=-1)
    seam = np.concatenate([[0.0], np.cumsum(d)])
    first = np.concatenate([np.zeros((1, *body.shape[1:])), np.cumsum(body, axis=0)])
    second = np.concatenate([[0.0], np.cumsum((body**2).sum(axis=-1).mean(axis=-1))])
    mismatch = (seam[lag : lag + count] - seam[:count]) / lag
    mean = (first[2 * lag : 2 * lag + count] - first[:count]) / (2 * lag)
    spread = (second[2 * lag : 2 * lag + count] - second[:count]) / (2 * lag)
    spread = np.maximum(spread - (mean**2).sum(axis=-1).mean(axis=-1), 0.0)
    ratio = np.where(spread > min_motion**2, np.sqrt(mismatch / np.maximum(2.0 * spread, 1e-300)), np.inf)
    start = int(np.argmin(ratio))
    return float(ratio[start]), start


def _best_seam(body, velocity, period: int, region: int, stride: int, dt: float) -> tuple[int, int]:
    """The best (start, stop) frame pair: start in the first cycle of the window at ``region``, stop about
    ``period`` frames later (± 2 strides)."""
    frame_count = body.shape[0]
    best = (math.inf, region, region + period)
    for length in range(max(1, period - 2 * stride), period + 2 * stride + 1):
        starts = np.arange(region, min(region + period + 1, frame_count - length - 1))
        if starts.size == 0:
            continue
        cost = _seam_costs(body, velocity, starts, starts + length, length * dt / (2 * math.pi))
        k = int(np.argmin(cost))
        if cost[k] < best[0]:
            best = (float(cost[k]), int(starts[k]), int(starts[k] + length))
    return best[1], best[2]


def _refine_stop(body, velocity, times, start: int, stop: int, tau: float) -> float:
    """Sub-frame stop time [s]: the best seam within a frame of ``stop``, poses interpolated between frames."""
    last = len(times) - 1
    at = np.clip(stop + np.linspace(-1.0, 1.0, 81), 0.0, last)
    lower = np.minimum(np.floor(at).astype(int), last - 1)
    frac = (at - lower)[:, None, None]
    pose = (1.0 - frac) * body[lower] + frac * body[lower + 1]
    vel = (1.0 - frac) * velocity[lower] + frac * velocity[lower + 1]
    cost = ((pose - body[start]) ** 2).sum(axis=-1).mean(axis=-1)
    cost += tau**2 * ((vel - velocity[start]) ** 2).sum(axis=-1).mean(axis=-1)
    return float(np.interp(at[int(np.argmin(cost))], np.arange(len(times)), times))


def _lerp_frames(times, values: NDArray[np.float64], at: float) -> NDArray[np.float64]:
    """``values`` (F, ...) linearly interpolated at time ``at`` [s] (exact on a frame)."""
    k = int(np.clip(np.searchsorted(times, at, side="right") - 1, 0, len(times) - 2))
    frac = float(np.clip((at - times[k]) / (times[k + 1] - times[k]), 0.0, 1.0))
    return values[k] if frac == 0.0 else (1.0 - frac) * values[k] + frac * values[k + 1]


def _window(traj, facts: BodyFacts, times, body, velocity, start_time: float, stop_time: float, *,
            start_frame: int, periodicity: float, threshold: float) -> LoopWindow:
    ends = np.array([start_time, stop_time])
    p = sample_positions(traj, ends)
    translation, yaw = root_motion(p, facts)
    b = body_pose(p, translation, yaw)
    mismatch = np.linalg.norm(b[1] - b[0], axis=-1)
    v_start, v_stop = _lerp_frames(times, velocity, start_time), _lerp_frames(times, velocity, stop_time)
    velocity_error = float(np.sqrt(((v_stop - v_start) ** 2).sum(axis=-1).mean()))
    travel = yaw_matrices(yaw[0]).T @ (translation[1] - translation[0])
    length = facts.body_length
    inside = (times >= start_time) & (times <= stop_time)
    cycle = body[inside]
    motion = float(np.sqrt(((cycle - cycle.mean(axis=0)) ** 2).sum(axis=-1).mean()) / length)
    if motion < MIN_MOTION:
        spread = f"body pose spread {100 * motion:.2f} % < {100 * MIN_MOTION:g} % of body length"
        periodic, reason = False, f"not periodic: it hardly moves ({spread})"
    elif not math.isfinite(periodicity):
        periodic, reason = False, "not periodic: no two consecutive cycles move enough to compare"
    elif periodicity > threshold:
        periodic, reason = False, f"not periodic: periodicity {periodicity:.3f} > {threshold:g}"
    else:
        periodic, reason = True, f"periodic (periodicity {periodicity:.3f} <= {threshold:g})"
    return LoopWindow(
        start_time=start_time,
        stop_time=stop_time,
        start_frame=start_frame,
        period=stop_time - start_time,
        loop_error=float(np.sqrt((mismatch**2).mean()) / length),
        loop_error_max=float(mismatch.max() / length),
        velocity_error=velocity_error / length,
        periodicity=periodicity,
        motion=motion,
        periodic=periodic,
        reason=reason,
        travel=(float(travel[0]), float(travel[1]), float(travel[2])),
        yaw_change=float(yaw[1] - yaw[0]),
        body_length=length,
    )
