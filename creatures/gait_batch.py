"""The gait metrics that natural-gait objectives score, for a whole population's recorded frames.

:func:`gait_terms` computes, for W worlds of one creature, the quantities :func:`crawlies.creatures.gait.
gait_report` reports of the same name — with the same functions and constants (:mod:`~crawlies.creatures.
bodyframe`, :mod:`~crawlies.creatures.footfall`) — minus what an objective does not need (gait names,
clearances, the loop search). tests/test_gait_objective.py checks that the two agree world by world.

Each world is computed on its own, from its own contiguous copy of its frames: a world's score must not
depend on which other worlds share its batch (NumPy's reductions may group a batched sum differently), or a
replay of one genome would not reproduce the fitness its generation logged (tests/test_gait_batch.py).
A 3D world's terms still depend on the NumPy release: the body rotation is an SVD from the LAPACK that
NumPy's wheel bundles, whose last bits changed between NumPy 2.4.6 (OpenBLAS 0.3.31) and 2.5.2 (0.3.34), so
a logged fitness replays bit for bit under the NumPy it was logged with. The feet are given (a
creature's legs' feet, :mod:`crawlies.creatures.limbs`), not read from the motion, so an objective cannot
be gamed by touching the ground with something else.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from crawlies.creatures.bodyframe import euler_angles, fit_rotations, forward_axis, yaw_matrices
from crawlies.creatures.footfall import CONTACT_MARGIN, MIN_PHASE, contact_mask, debounce
from crawlies.creatures.gait import MIN_TRAVEL_SPEED, MOTION_WINDOW, heading_error, jitter, smooth
from crawlies.creatures.spec import CreatureSpec


@dataclass(frozen=True, eq=False)
class GaitTerms:
    """Per-world gait metrics (every array shape (W,) but ``duty_factors``); definitions as in
    :class:`~crawlies.creatures.gait.GaitReport` of the same name.

    Attributes:
        forward_distance: ∫ v_h · heading dt [m].
        lateral_drift: ∫ v_h · right dt [m] (0 in 2D).
        mean_speed: Horizontal COM path length / duration [m/s].
        heading_error_deg: Speed-weighted angle of the COM velocity from the heading [deg] (0 when still).
        net_yaw_deg: Yaw turned, last frame minus first [deg] (0 in 2D).
        tilt_mean_deg: Mean angle of the body's up axis from the vertical [deg].
        stance_slip: Stance-weighted mean foot speed in stance over the mean COM speed [-] (NaN when still).
        foot_contact_share: Share of ground contacts made by the feet [-].
        foot_down_share: Share of frames with a foot down [-].
        duty_factors: Each foot's share of frames in stance [-], shape (W, K).
        backward_share: Share of the frames whose COM velocity points backward along the heading [-].
        jitter: Share of the motion energy above twice the stride frequency [-]
            (:func:`crawlies.creatures.gait.jitter`), the stride frequency being the one given per world (the
            controller's); NaN where none is given or nothing moves.
    """

    forward_distance: NDArray[np.float64]
    lateral_drift: NDArray[np.float64]
    mean_speed: NDArray[np.float64]
    heading_error_deg: NDArray[np.float64]
    net_yaw_deg: NDArray[np.float64]
    tilt_mean_deg: NDArray[np.float64]
    stance_slip: NDArray[np.float64]
    foot_contact_share: NDArray[np.float64]
    foot_down_share: NDArray[np.float64]
    duty_factors: NDArray[np.float64]
    backward_share: NDArray[np.float64]
    jitter: NDArray[np.float64]


def _travel(spec: CreatureSpec, positions: NDArray[np.float64], axis: NDArray[np.float64], dt: float) -> dict:
    """Travel and posture of one world's frames (F, N, 3), as gait._body_frame, _travel and _posture."""
    planar = spec.dims == 2
    com, rotation = fit_rotations(positions, spec.rest_positions, spec.masses, planar=planar)
    yaw = euler_angles(rotation, axis, planar=planar)[0]
    turn = yaw_matrices(yaw)
    heading, right = turn @ axis, turn @ np.cross(axis, np.array([0.0, 1.0, 0.0]))
    smoothed = smooth(com, 2 * round(MOTION_WINDOW / (2.0 * dt)) + 1) * np.array([1.0, 0.0, 1.0])
    velocity = np.gradient(smoothed, dt, axis=0)
    along = np.einsum("fk,fk->f", velocity, heading)
    length = float(np.linalg.norm(np.diff(smoothed, axis=0), axis=1).sum())
    mean_speed = length / (dt * (positions.shape[0] - 1))
    still = mean_speed < MIN_TRAVEL_SPEED * spec.body_length
    up = rotation[:, :, 1]
    return {
        "forward_distance": float(np.trapezoid(along, dx=dt)),
        "lateral_drift": 0.0 if planar else float(np.trapezoid(np.einsum("fk,fk->f", velocity, right), dx=dt)),
        "mean_speed": mean_speed,
        "heading_error_deg": 0.0 if still else (heading_error(velocity, heading) or 0.0),
        "net_yaw_deg": 0.0 if planar else float(np.degrees(yaw[-1] - yaw[0])),
        "tilt_mean_deg": float(np.degrees(np.abs(np.arctan2(np.hypot(up[:, 0], up[:, 2]), up[:, 1]))).mean()),
        "backward_share": float((along < 0).mean()),
    }


def _footing(spec: CreatureSpec, positions: NDArray[np.float64], feet: NDArray[np.intp], dt: float,
             mean_speed: float) -> dict:
    """Foot terms of one world's frames (F, N, 3), as gait._footing and footfall."""
    radii = np.array([node.radius for node in spec.nodes])
    contact = contact_mask(positions, radii, margin=CONTACT_MARGIN)
    foot_contact = contact[:, feet]
    stance = debounce(foot_contact, max(1, round(MIN_PHASE / dt)))
    step = np.linalg.norm(np.diff(positions[:, feet], axis=0)[..., ::2], axis=-1) / dt  # (F-1, K) [m/s]
    planted = stance[1:] & stance[:-1]
    count = planted.sum(axis=0)
    per_foot = np.where(count > 0, (step * planted).sum(axis=0) / np.maximum(count, 1), np.nan)
    weighted = np.nansum(per_foot * count) / count.sum() if count.sum() else np.nan
    moving = mean_speed >= MIN_TRAVEL_SPEED * spec.body_length
    total = int(np.count_nonzero(contact))
    return {
        "stance_slip": float(weighted / mean_speed) if moving else float("nan"),
        "foot_contact_share": float(np.count_nonzero(foot_contact) / total) if total else 1.0,
        "foot_down_share": float(np.any(foot_contact, axis=1).mean()),
        "duty_factors": stance.mean(axis=0),
    }


def gait_terms(
    spec: CreatureSpec,
    times: NDArray[np.float64],
    positions: NDArray[np.float64],
    feet: NDArray[np.intp] | list[int],
    *,
    forward: tuple[float, float, float] | None = None,
    stride_frequency: NDArray[np.float64] | None = None,
) -> GaitTerms:
    """The objective-facing gait metrics of W recorded rollouts of ``spec``.

    Args:
        spec: The creature.
        times: Frame times [s], uniformly spaced, shape (F,).
        positions: Node positions [m], shape (W, F, N, 3), finite (a failed world's frozen frames are fine).
        feet: Node indices of the feet, shape (K,).
        forward: The body's forward axis at rest (default the spec's, else +x).
        stride_frequency: Per world, the stride frequency [Hz] the jitter is measured against (the
            controller's: the gait report takes it from the footfalls instead), shape (W,); NaN or ``None``:
            no jitter term.
    """
    dt = float(times[1] - times[0])
    axis = forward_axis(forward if forward is not None else getattr(spec, "forward", None), dims=spec.dims)
    feet = np.asarray(feet, dtype=np.intp)
    positions = np.asarray(positions, dtype=np.float64)
    strides = np.full(len(positions), np.nan) if stride_frequency is None else np.asarray(stride_frequency, float)
    rows = []
    for world, stride in zip(positions, strides, strict=True):
        p = np.array(world, dtype=np.float64, order="C", copy=True)  # the same memory layout for every batch
        travel = _travel(spec, p, axis, dt)
        shaking = jitter(np.gradient(p, dt, axis=0), spec.masses, dt, stride) if np.isfinite(stride) else None
        rows.append({**travel, **_footing(spec, p, feet, dt, travel["mean_speed"]),
                     "jitter": np.nan if shaking is None else shaking})
    return GaitTerms(**{f.name: np.array([row[f.name] for row in rows], dtype=np.float64)
                        for f in fields(GaitTerms)})
